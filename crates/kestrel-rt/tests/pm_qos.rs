//! The CPU latency request against the kernel's own device: while
//! [`CpuLatencyRequest`] is held, `/dev/cpu_dma_latency` reads back the value
//! (the kernel's effective constraint is the minimum of all requests, so 0 is
//! what it reads whatever else is open); once dropped, the kernel's value is
//! what it was before. Needs root: FAILS when `CI` is set and the device cannot
//! be opened, and `prerequisite_cpu_dma_latency` fails visibly otherwise.
#![allow(clippy::unwrap_used, clippy::expect_used)]

#[path = "../../../tests/support/prereq.rs"]
mod prereq;

use kestrel_rt::{CpuLatencyRequest, effective_cpu_latency_us};

#[test]
fn prerequisite_cpu_dma_latency() {
    prereq::CPU_DMA_LATENCY.assert_present();
}

#[test]
fn the_kernel_holds_the_request_while_it_lives_and_drops_it_after() {
    if !prereq::CPU_DMA_LATENCY.available() {
        return;
    }
    let before = effective_cpu_latency_us().unwrap();
    let r = CpuLatencyRequest::hold(0).unwrap();
    assert_eq!(
        effective_cpu_latency_us().unwrap(),
        0,
        "held: the kernel reads 0"
    );
    drop(r);
    let after = effective_cpu_latency_us().unwrap();
    // Another holder of the device (tuned, another test binary) may change
    // the effective value meanwhile; ours must be gone unless `before` was
    // already 0.
    if before != 0 {
        assert_ne!(
            after, 0,
            "released: the request must end when dropped (before: {before})"
        );
    }
}
