//! In-process publish + receive of one `ImuSample`: kestrel-bus wrapper vs
//! raw iceoryx2 (same node, same QoS), poll and event modes.
//! Run: `cargo bench -p kestrel-system-tests --bench bus`.
#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

use criterion::{Criterion, criterion_group, criterion_main};
use iceoryx2::prelude::*;
use kestrel_bus::msg::ImuSample;
use kestrel_bus::{Bus, BusOptions, WaitStrategy, now_ns};
use std::hint::black_box;
use std::time::Duration;

fn sample() -> ImuSample {
    ImuSample {
        quaternion_wxyz: [1.0, 0.0, 0.0, 0.0],
        angular_rate_rps: [0.1, 0.2, 0.3],
        ..Default::default()
    }
}

fn bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("bus_imu_pub_recv");
    g.sample_size(30)
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(2));

    for events in [false, true] {
        let mode = if events { "event" } else { "poll" };
        let instance = format!("crit{}_{mode}", std::process::id());
        let bus =
            Bus::open(&BusOptions::new(instance.as_str(), "bench").with_events(events)).unwrap();

        // wrapper
        let mut p = bus.publisher::<ImuSample>().unwrap();
        let mut s = bus.subscriber::<ImuSample>().unwrap();
        let mut w = bus
            .waiter(if events {
                WaitStrategy::Event
            } else {
                WaitStrategy::Poll
            })
            .unwrap();
        w.attach(&s).unwrap();
        let m = sample();
        g.bench_function(format!("wrapper_{mode}"), |b| {
            b.iter(|| {
                p.publish(black_box(&m)).unwrap();
                black_box(w.wait_until(now_ns() + 1_000_000_000).unwrap());
                black_box(s.receive().unwrap())
            })
        });

        // raw iceoryx2 on the same node
        let node = bus.iceoryx2_node();
        let name = ServiceName::new("raw_imu").unwrap();
        let svc = node
            .service_builder(&name)
            .publish_subscribe::<ImuSample>()
            .enable_safe_overflow(true)
            .subscriber_max_buffer_size(16)
            .open_or_create()
            .unwrap();
        let rp = svc.publisher_builder().create().unwrap();
        let rs = svc.subscriber_builder().buffer_size(16).create().unwrap();
        let ev = events.then(|| {
            node.service_builder(&name)
                .event()
                .open_or_create()
                .unwrap()
        });
        let notifier = ev.as_ref().map(|e| e.notifier_builder().create().unwrap());
        let listener = ev.as_ref().map(|e| e.listener_builder().create().unwrap());
        g.bench_function(format!("raw_{mode}"), |b| {
            b.iter(|| {
                rp.loan_uninit()
                    .unwrap()
                    .write_payload(black_box(m))
                    .send()
                    .unwrap();
                if let (Some(n), Some(l)) = (&notifier, &listener) {
                    n.notify().unwrap();
                    l.timed_wait(|_| {}, Duration::from_secs(1)).unwrap();
                }
                let got = rs.receive().unwrap().map(|x| *x.payload());
                black_box(got)
            })
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
