//! The per-loop calls of the device layer do not allocate: `ImuCapture::read` and
//! `EscOutputs::set_thrusts` with the plain-file writer (`KernelSysfs`, what a board uses),
//! counted by a global allocator on the calling thread.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use kestrel_hw::config::{EscProtocol, ImuConfig, LinuxIoConfig, MotorChannel, PwmConfig};
use kestrel_hw::emulated::{EmulatedSysfs, EmulatedTree, IioFrameWriter, mpu6050_channels};
use kestrel_hw::iio::ImuCapture;
use kestrel_hw::pwm::EscOutputs;
use kestrel_hw::sysfs::{KernelSysfs, Sysfs};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::collections::BTreeMap;

struct Counting;
thread_local! {
    static COUNT: Cell<bool> = const { Cell::new(false) };
    static N: Cell<u64> = const { Cell::new(0) };
}
// SAFETY: forwards to the system allocator; only counts.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        if COUNT.with(Cell::get) {
            N.with(|n| n.set(n.get() + 1));
        }
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(p, l) }
    }
}
#[global_allocator]
static A: Counting = Counting;

fn counted<R>(f: impl FnOnce() -> R) -> (R, u64) {
    N.with(|n| n.set(0));
    COUNT.with(|c| c.set(true));
    let r = f();
    COUNT.with(|c| c.set(false));
    (r, N.with(Cell::get))
}

#[test]
fn imu_read_and_thrust_writes_do_not_allocate() {
    let d = tempfile::tempdir().unwrap();
    let t = EmulatedTree::new(d.path()).unwrap();
    t.add_iio_device(
        0,
        "mpu6050",
        &mpu6050_channels(),
        &[("anglvel", "0.001"), ("accel", "0.004")],
    )
    .unwrap();
    t.add_pwm_chip(0, 4).unwrap();
    let s = EmulatedSysfs::new();
    for ch in 0..4u32 {
        s.write(
            &d.path().join("sys/class/pwm/pwmchip0/export"),
            ch.to_string().as_bytes(),
        )
        .unwrap();
    }
    let pwm = PwmConfig {
        protocol: EscProtocol::Pwm,
        rate_hz: 400.0,
        min_us: 1000.0,
        idle_us: 1100.0,
        max_us: 2000.0,
        arm_delay_ms: 0.0,
        thrust_curve: vec![[0.0, 1100.0], [12.0, 2000.0]],
        motor_test_max_us: None,
        motors: (0..4)
            .map(|c| MotorChannel {
                chip: 0,
                channel: c,
            })
            .collect(),
    };
    let cfg = LinuxIoConfig {
        device_root: d.path().to_path_buf(),
        imu: ImuConfig {
            device: "iio:device0".into(),
            expect_name: None,
            trigger: None,
            buffer_length: 16,
            axes: ["+x".into(), "+y".into(), "+z".into()],
            magnetometer: false,
            gap_timeout_ms: 50.0,
        },
        pwm: pwm.clone(),
    };
    let mut imu = ImuCapture::open(&cfg, Box::new(KernelSysfs)).unwrap();
    let w = IioFrameWriter::new(&t, 0).unwrap();
    let v: BTreeMap<String, f64> = [
        ("accel_z".to_string(), -9.81),
        ("timestamp".to_string(), 5.0),
    ]
    .into();
    w.push(&vec![w.encode(&v); 100]).unwrap();
    let mut out = EscOutputs::open(&pwm, d.path(), &KernelSysfs).unwrap();
    out.arm().unwrap();
    let (n_read, allocs) = counted(|| {
        let mut n = 0;
        while let Ok(Some(_)) = imu.read() {
            n += 1;
        }
        n
    });
    assert_eq!(n_read, 100);
    assert_eq!(allocs, 0, "ImuCapture::read allocated");
    let (ok, allocs) = counted(|| (0..100).all(|k| out.set_thrusts([0.05 * k as f64; 4]).is_ok()));
    assert!(ok);
    assert_eq!(allocs, 0, "EscOutputs::set_thrusts allocated");
    assert_eq!(
        t.pwm_attr(0, 3, "duty_cycle"),
        ((1100.0 + 4.95 / 12.0 * 900.0) * 1000.0f64)
            .round()
            .to_string()
    );
}
