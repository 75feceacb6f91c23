//! The per-tick calls of the hardware io backend (`LinuxIo::sense`, `apply`, `step`,
//! `fault`) do not allocate, with the plain-file writer a board uses (`KernelSysfs`) on an
//! emulated tree; counted by a global allocator on the calling thread.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use kestrel_bus::msg::{ActuatorCommand, Header};
use kestrel_hw::emulated::{EmulatedSysfs, EmulatedTree, IioFrameWriter, mpu6050_channels};
use kestrel_hw::sysfs::{KernelSysfs, Sysfs};
use kestrel_nodes::{IoBackend, LinuxIo};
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

const HW: &str = r#"
[io.linux]
device_root = "ROOT"
[io.linux.imu]
device = "iio:device0"
expect_name = "mpu6050"
[io.linux.pwm]
protocol = "pwm"
rate_hz = 400.0
min_us = 1000.0
idle_us = 1100.0
max_us = 2000.0
arm_delay_ms = 0.0
thrust_curve = [[0.0, 1100.0], [12.0, 2000.0]]
[[io.linux.pwm.motors]]
chip = 0
channel = 0
[[io.linux.pwm.motors]]
chip = 0
channel = 1
[[io.linux.pwm.motors]]
chip = 0
channel = 2
[[io.linux.pwm.motors]]
chip = 0
channel = 3
"#;

#[test]
fn linux_io_tick_does_not_allocate() {
    let d = tempfile::tempdir().unwrap();
    let root = d.path().join("root");
    let t = EmulatedTree::new(&root).unwrap();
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
            &root.join("sys/class/pwm/pwmchip0/export"),
            ch.to_string().as_bytes(),
        )
        .unwrap();
    }
    let hw = d.path().join("hw.toml");
    std::fs::write(&hw, HW.replace("ROOT", &root.display().to_string())).unwrap();
    let cfg = kestrel_hw::load_hardware_file(&hw).unwrap();
    let mut io = LinuxIo::open(&cfg, 1_000_000, KernelSysfs).unwrap();
    io.set_epoch_ns(0);
    let w = IioFrameWriter::new(&t, 0).unwrap();
    let scans: Vec<Vec<u8>> = (0..=100u64)
        .map(|k| {
            let v: BTreeMap<String, f64> = [
                ("accel_z".to_string(), -9.81),
                ("anglvel_x".to_string(), 0.01 * k as f64),
                ("timestamp".to_string(), (k * 1_000_000) as f64),
            ]
            .into();
            w.encode(&v)
        })
        .collect();
    // One scan per tick (as the device delivers them), appended through a file opened before (no allocation).
    let mut dev = std::fs::OpenOptions::new()
        .append(true)
        .open(root.join("dev/iio:device0"))
        .unwrap();
    use std::io::Write;
    let cmd = |k: u64| ActuatorCommand {
        header: Header {
            stamp_ns: k * 1_000_000,
            seq: k + 1,
            ..Header::default()
        },
        rotor_thrust_n: [0.05 * k as f64; 4],
        armed: 1,
        ..ActuatorCommand::default()
    };
    // Tick 0 outside the count (arming).
    dev.write_all(&scans[0]).unwrap();
    assert!(io.sense().1.is_some());
    io.apply(&cmd(0));
    io.step();
    let (published, allocs) = counted(|| {
        let mut n = 0;
        for k in 1..=100u64 {
            dev.write_all(&scans[k as usize]).unwrap();
            let (_, s) = io.sense();
            n += u64::from(s.is_some());
            io.apply(&cmd(k));
            io.step();
            while io.fault().is_some() {}
        }
        n
    });
    assert_eq!(published, 100);
    assert_eq!(allocs, 0, "LinuxIo's tick allocated");
    // The last command went out: 5 N → 1100 + 5/12 · 900 µs.
    assert_eq!(
        t.pwm_attr(0, 3, "duty_cycle"),
        ((1100.0 + 5.0 / 12.0 * 900.0) * 1000.0f64)
            .round()
            .to_string()
    );
}
