//! The device layer against an emulated sysfs/devfs tree whose checker applies the
//! kernel's rules (see `kestrel_hw::emulated`).
#![allow(clippy::unwrap_used, clippy::expect_used)]

use kestrel_hw::HwError;
use kestrel_hw::config::{EscProtocol, ImuConfig, LinuxIoConfig, MotorChannel, PwmConfig};
use kestrel_hw::emulated::{
    ChannelSpec, EmulatedSysfs, EmulatedTree, IioFrameWriter, mpu6050_channels,
};
use kestrel_hw::iio::ImuCapture;
use kestrel_hw::pwm::{ArmState, EscOutputs};
use kestrel_hw::sysfs::Sysfs;
use std::collections::BTreeMap;
use std::path::Path;

// inv_mpu6050 scales: gyro ±2000 dps -> 0.001064724 rad/s per LSB, accel ±16 g -> 0.004788403 m/s² per LSB.
const GYRO_SCALE: f64 = 0.001064724;
const ACCEL_SCALE: f64 = 0.004788403;

fn pwm_cfg(protocol: EscProtocol, rate_hz: f64) -> PwmConfig {
    let (min, idle, max) = match protocol {
        EscProtocol::Pwm => (1000.0, 1100.0, 2000.0),
        EscProtocol::Oneshot125 => (125.0, 137.5, 250.0),
    };
    PwmConfig {
        protocol,
        rate_hz,
        min_us: min,
        idle_us: idle,
        max_us: max,
        arm_delay_ms: 0.0,
        thrust_curve: vec![[0.0, idle], [6.0, (idle + max) / 2.0], [12.0, max]],
        motor_test_max_us: None,
        motors: (0..4)
            .map(|c| MotorChannel {
                chip: 0,
                channel: c,
            })
            .collect(),
    }
}

fn cfg(root: &Path) -> LinuxIoConfig {
    LinuxIoConfig {
        device_root: root.to_path_buf(),
        imu: ImuConfig {
            device: "iio:device0".into(),
            expect_name: Some("mpu6050".into()),
            trigger: Some("mpu6050-dev0".into()),
            buffer_length: 32,
            axes: ["+x".into(), "+y".into(), "+z".into()],
            magnetometer: false,
            gap_timeout_ms: 50.0,
        },
        pwm: pwm_cfg(EscProtocol::Pwm, 400.0),
    }
}

fn mpu_tree(dir: &Path) -> EmulatedTree {
    let t = EmulatedTree::new(dir).unwrap();
    t.add_iio_device(
        0,
        "mpu6050",
        &mpu6050_channels(),
        &[
            ("anglvel", "0.001064724"),
            ("accel", "0.004788403"),
            ("temp", "2.941176"),
        ],
    )
    .unwrap();
    t
}

fn read_attr(p: &Path) -> String {
    std::fs::read_to_string(p).unwrap().trim().to_string()
}

#[test]
fn mpu6050_layout_is_programmed_and_hand_built_scans_decode_to_si() {
    let d = tempfile::tempdir().unwrap();
    let tree = mpu_tree(d.path());
    let sysfs = EmulatedSysfs::new();
    let mut imu = ImuCapture::open(&cfg(d.path()), Box::new(sysfs.clone())).unwrap();
    let dir = tree.iio_dir(0);
    // Exactly the channels Kestrel needs; temp off; buffer on; monotonic stamps.
    assert_eq!(read_attr(&dir.join("scan_elements/in_temp_en")), "0");
    for c in [
        "accel_x",
        "accel_y",
        "accel_z",
        "anglvel_x",
        "anglvel_y",
        "anglvel_z",
        "timestamp",
    ] {
        assert_eq!(
            read_attr(&dir.join(format!("scan_elements/in_{c}_en"))),
            "1",
            "{c}"
        );
    }
    assert_eq!(read_attr(&dir.join("buffer/enable")), "1");
    assert_eq!(read_attr(&dir.join("buffer/length")), "32");
    assert_eq!(
        read_attr(&dir.join("trigger/current_trigger")),
        "mpu6050-dev0"
    );
    assert_eq!(read_attr(&dir.join("current_timestamp_clock")), "monotonic");
    // The enable write came last (after every scan element and the length).
    let log = sysfs.log();
    assert!(log.last().unwrap().0.ends_with("buffer/enable"));
    // Layout by hand (kernel rule): 6 x be16 = 12 bytes, timestamp aligned to 8 -> 16, total 24.
    assert_eq!(imu.layout().scan_bytes, 24);
    assert!(imu.read().unwrap().is_none(), "no scan yet");
    // One scan built byte by byte: accel (1, -2, 2048), gyro (-1000, 0, 32767), t = 123456789012.
    let mut scan = Vec::new();
    for v in [1i16, -2, 2048, -1000, 0, 32767] {
        scan.extend_from_slice(&v.to_be_bytes());
    }
    scan.extend_from_slice(&[0xEE; 4]); // padding: ignored
    scan.extend_from_slice(&123_456_789_012i64.to_le_bytes());
    // Delivered in two pieces: the reader keeps the partial scan.
    std::fs::write(d.path().join("dev/iio:device0"), &scan[..10]).unwrap();
    assert!(imu.read().unwrap().is_none());
    let mut f = std::fs::OpenOptions::new()
        .append(true)
        .open(d.path().join("dev/iio:device0"))
        .unwrap();
    std::io::Write::write_all(&mut f, &scan[10..]).unwrap();
    let r = imu.read().unwrap().expect("a whole scan");
    assert_eq!(r.timestamp_ns, 123_456_789_012);
    let expect_acc = [1.0 * ACCEL_SCALE, -2.0 * ACCEL_SCALE, 2048.0 * ACCEL_SCALE];
    let expect_gyr = [-1000.0 * GYRO_SCALE, 0.0, 32767.0 * GYRO_SCALE];
    for i in 0..3 {
        assert!(
            (r.accel_mps2[i] - expect_acc[i]).abs() < 1e-12,
            "{:?}",
            r.accel_mps2
        );
        assert!(
            (r.gyro_rps[i] - expect_gyr[i]).abs() < 1e-12,
            "{:?}",
            r.gyro_rps
        );
    }
    assert!(r.magn_t.is_none());
    drop(imu);
    assert_eq!(
        read_attr(&dir.join("buffer/enable")),
        "0",
        "buffer off on drop"
    );
}

#[test]
fn mixed_sizes_shifts_endianness_magnetometer_and_axis_map() {
    let d = tempfile::tempdir().unwrap();
    let tree = EmulatedTree::new(d.path()).unwrap();
    let mut ch = vec![
        ChannelSpec::new("anglvel_x", 0, "le:s32/32>>0"),
        ChannelSpec::new("anglvel_y", 1, "le:s32/32>>0"),
        ChannelSpec::new("anglvel_z", 2, "le:s32/32>>0"),
        ChannelSpec::new("accel_x", 3, "be:s12/16>>4"),
        ChannelSpec::new("accel_y", 4, "be:s12/16>>4"),
        ChannelSpec::new("accel_z", 5, "be:s12/16>>4"),
        ChannelSpec::new("magn_x", 6, "le:s16/16>>0"),
        ChannelSpec::new("magn_y", 7, "le:s16/16>>0"),
        ChannelSpec::new("magn_z", 8, "le:s16/16>>0"),
        ChannelSpec::new("timestamp", 9, "le:s64/64>>0"),
    ];
    ch[2].scale = Some("0.00002".into()); // per-channel scale overrides the shared one
    tree.add_iio_device(
        3,
        "bmx",
        &ch,
        &[
            ("anglvel", "0.00001"),
            ("accel", "0.0098"),
            ("magn", "0.0015"),
        ],
    )
    .unwrap();
    std::fs::write(tree.iio_dir(3).join("in_accel_offset"), "-3\n").unwrap();
    let mut c = cfg(d.path());
    c.imu.device = "iio:device3".into();
    c.imu.expect_name = None;
    c.imu.trigger = None;
    c.imu.magnetometer = true;
    // body x = sensor y, body y = sensor x, body z = -sensor z
    c.imu.axes = ["+y".into(), "+x".into(), "-z".into()];
    let mut imu = ImuCapture::open(&c, Box::new(EmulatedSysfs::new())).unwrap();
    // By hand: 3 x 4 = 12, 3 x 2 -> 18, 3 x 2 -> 24, ts at 24 -> 32.
    assert_eq!(imu.layout().scan_bytes, 32);
    assert_eq!(imu.layout().get("timestamp").unwrap().offset, 24);
    let w = IioFrameWriter::new(&tree, 3).unwrap();
    assert_eq!(w.scan_bytes(), 32);
    let mut scans = Vec::new();
    let mut truth = Vec::new();
    for k in 0..50 {
        let t = k as f64 * 0.01;
        let v: BTreeMap<String, f64> = [
            ("anglvel_x", (3.0 * t).sin()),
            ("anglvel_y", -0.5 + t),
            ("anglvel_z", 0.2 * t),
            ("accel_x", 9.0 * (2.0 * t).cos()),
            ("accel_y", -3.0 + t),
            ("accel_z", -9.81),
            ("magn_x", 0.21),
            ("magn_y", -0.4),
            ("magn_z", 0.33),
            ("timestamp", 1e9 + 2e6 * k as f64),
        ]
        .into_iter()
        .map(|(a, b)| (a.to_string(), b))
        .collect();
        scans.push(w.encode(&v));
        truth.push(v);
    }
    w.push(&scans).unwrap();
    let mut n = 0;
    while let Some(r) = imu.read().unwrap() {
        let v = &truth[n];
        assert_eq!(r.timestamp_ns, 1_000_000_000 + 2_000_000 * n as i64);
        let gx = v["anglvel_x"];
        let gy = v["anglvel_y"];
        let gz = v["anglvel_z"];
        assert!((r.gyro_rps[0] - gy).abs() <= 0.5e-5 + 1e-12);
        assert!((r.gyro_rps[1] - gx).abs() <= 0.5e-5 + 1e-12);
        assert!((r.gyro_rps[2] + gz).abs() <= 1e-5 + 1e-12);
        // 12-bit accel with offset -3 LSB: quantised to 0.0098 m/s^2.
        assert!(
            (r.accel_mps2[0] - v["accel_y"]).abs() <= 0.0049 + 1e-9,
            "{:?}",
            r.accel_mps2
        );
        assert!((r.accel_mps2[1] - v["accel_x"]).abs() <= 0.0049 + 1e-9);
        assert!((r.accel_mps2[2] - 9.81).abs() <= 0.0049 + 1e-9);
        let m = r.magn_t.unwrap();
        assert!((m[0] - (-0.4e-4)).abs() < 0.00075e-4 + 1e-15, "{m:?}");
        assert!((m[2] - (-0.33e-4)).abs() < 0.00075e-4 + 1e-15);
        n += 1;
    }
    assert_eq!(n, 50);
    assert_eq!(imu.scans(), 50);
}

fn err_text(r: Result<ImuCapture, HwError>) -> String {
    r.map(|_| ()).unwrap_err().to_string()
}

#[test]
fn bad_devices_give_typed_errors_naming_the_path() {
    let d = tempfile::tempdir().unwrap();
    let _tree = EmulatedTree::new(d.path()).unwrap();
    let c = cfg(d.path());
    let e = ImuCapture::open(&c, Box::new(EmulatedSysfs::new())).unwrap_err();
    assert!(matches!(e, HwError::Missing { .. }), "{e}");
    assert!(e.to_string().contains("iio:device0"), "{e}");

    // Missing gyro z channel.
    let d = tempfile::tempdir().unwrap();
    let tree = EmulatedTree::new(d.path()).unwrap();
    let ch: Vec<_> = mpu6050_channels()
        .into_iter()
        .filter(|c| c.name != "anglvel_z")
        .collect();
    tree.add_iio_device(
        0,
        "mpu6050",
        &ch,
        &[("anglvel", "0.001"), ("accel", "0.001")],
    )
    .unwrap();
    let e = ImuCapture::open(&cfg(d.path()), Box::new(EmulatedSysfs::new())).unwrap_err();
    assert!(matches!(e, HwError::Layout { .. }), "{e}");
    assert!(
        e.to_string().contains("in_anglvel_z") && e.to_string().contains("scan_elements"),
        "{e}"
    );

    // Unparsable scale.
    let d = tempfile::tempdir().unwrap();
    let tree = mpu_tree(d.path());
    std::fs::write(tree.iio_dir(0).join("in_accel_scale"), "0,0047\n").unwrap();
    let t = err_text(ImuCapture::open(
        &cfg(d.path()),
        Box::new(EmulatedSysfs::new()),
    ));
    assert!(t.contains("in_accel_scale") && t.contains("0,0047"), "{t}");

    // Unparsable type, and a wrong device name.
    let d = tempfile::tempdir().unwrap();
    let tree = mpu_tree(d.path());
    std::fs::write(
        tree.iio_dir(0).join("scan_elements/in_anglvel_y_type"),
        "le:s16\n",
    )
    .unwrap();
    let t = err_text(ImuCapture::open(
        &cfg(d.path()),
        Box::new(EmulatedSysfs::new()),
    ));
    assert!(
        t.contains("in_anglvel_y_type") && t.contains("le:s16/16>>0"),
        "{t}"
    );
    let d = tempfile::tempdir().unwrap();
    let _tree = mpu_tree(d.path());
    let mut c = cfg(d.path());
    c.imu.expect_name = Some("icm42600".into());
    let t = err_text(ImuCapture::open(&c, Box::new(EmulatedSysfs::new())));
    assert!(
        t.contains("\"mpu6050\"") && t.contains("icm42600") && t.contains("name"),
        "{t}"
    );

    // A timestamp that is not s64.
    let d = tempfile::tempdir().unwrap();
    let tree = mpu_tree(d.path());
    std::fs::write(
        tree.iio_dir(0).join("scan_elements/in_timestamp_type"),
        "le:s32/32>>0\n",
    )
    .unwrap();
    let t = err_text(ImuCapture::open(
        &cfg(d.path()),
        Box::new(EmulatedSysfs::new()),
    ));
    assert!(t.contains("in_timestamp_type") && t.contains("64"), "{t}");
}

#[test]
fn the_checker_refuses_what_the_kernel_refuses() {
    let d = tempfile::tempdir().unwrap();
    let tree = mpu_tree(d.path());
    tree.add_pwm_chip(0, 2).unwrap();
    let s = EmulatedSysfs::new();
    let chip = d.path().join("sys/class/pwm/pwmchip0");
    let os = |r: std::io::Result<()>| r.unwrap_err().raw_os_error();
    assert_eq!(os(s.write(&chip.join("export"), b"2")), Some(libc::EINVAL));
    s.write(&chip.join("export"), b"1").unwrap();
    assert_eq!(os(s.write(&chip.join("export"), b"1")), Some(libc::EBUSY));
    let p = tree.pwm_dir(0, 1);
    assert_eq!(
        os(s.write(&p.join("enable"), b"1")),
        Some(libc::EINVAL),
        "enable with period 0"
    );
    assert_eq!(
        os(s.write(&p.join("duty_cycle"), b"5")),
        Some(libc::EINVAL),
        "duty > period"
    );
    s.write(&p.join("period"), b"20000000").unwrap();
    s.write(&p.join("duty_cycle"), b"1500000").unwrap();
    assert_eq!(
        os(s.write(&p.join("period"), b"1000000")),
        Some(libc::EINVAL),
        "period < duty"
    );
    s.write(&p.join("enable"), b"1").unwrap();
    assert_eq!(
        os(s.write(&p.join("polarity"), b"inversed")),
        Some(libc::EBUSY)
    );
    assert_eq!(os(s.write(&p.join("enable"), b"2")), Some(libc::EINVAL));
    // IIO: no channel enabled -> EINVAL; scan elements locked while the buffer runs.
    let dir = tree.iio_dir(0);
    assert_eq!(
        os(s.write(&dir.join("buffer/enable"), b"1")),
        Some(libc::EINVAL)
    );
    s.write(&dir.join("scan_elements/in_accel_x_en"), b"1")
        .unwrap();
    s.write(&dir.join("buffer/enable"), b"1").unwrap();
    assert_eq!(
        os(s.write(&dir.join("scan_elements/in_accel_y_en"), b"1")),
        Some(libc::EBUSY)
    );
    assert_eq!(
        os(s.write(&dir.join("buffer/length"), b"8")),
        Some(libc::EBUSY)
    );
}

fn duty(tree: &EmulatedTree, ch: u32) -> u64 {
    tree.pwm_attr(0, ch, "duty_cycle").parse().unwrap()
}

#[test]
fn pwm_channels_are_programmed_in_kernel_order_from_any_prior_state() {
    let d = tempfile::tempdir().unwrap();
    let tree = EmulatedTree::new(d.path()).unwrap();
    tree.add_pwm_chip(0, 4).unwrap();
    let s = EmulatedSysfs::new();
    // Channel 1 left behind by another program: 50 Hz servo pulse, enabled, inversed.
    let chip = d.path().join("sys/class/pwm/pwmchip0");
    s.write(&chip.join("export"), b"1").unwrap();
    let p1 = tree.pwm_dir(0, 1);
    s.write(&p1.join("polarity"), b"inversed").unwrap();
    s.write(&p1.join("period"), b"20000000").unwrap();
    s.write(&p1.join("duty_cycle"), b"1500000").unwrap();
    s.write(&p1.join("enable"), b"1").unwrap();
    // OneShot125 at 2 kHz: period 500 µs < the old 1500 µs duty: duty must go down first.
    let c = pwm_cfg(EscProtocol::Oneshot125, 2000.0);
    let out = EscOutputs::open(&c, d.path(), &s).unwrap();
    assert_eq!(out.state(), ArmState::Disarmed);
    for ch in 0..4 {
        assert_eq!(tree.pwm_attr(0, ch, "period"), "500000", "ch {ch}");
        assert_eq!(duty(&tree, ch), 125_000, "safe pulse 125 µs on ch {ch}");
        assert_eq!(tree.pwm_attr(0, ch, "enable"), "1");
        assert_eq!(tree.pwm_attr(0, ch, "polarity"), "normal");
    }
}

#[test]
fn arming_thrust_curve_nan_and_drop_leave_motors_safe() {
    let d = tempfile::tempdir().unwrap();
    let tree = EmulatedTree::new(d.path()).unwrap();
    tree.add_pwm_chip(0, 8).unwrap();
    let s = EmulatedSysfs::new();
    let mut c = pwm_cfg(EscProtocol::Pwm, 400.0);
    c.arm_delay_ms = 60_000.0;
    let mut out = EscOutputs::open(&c, d.path(), &s).unwrap();
    for ch in 0..4 {
        assert_eq!(tree.pwm_attr(0, ch, "period"), "2500000");
        assert_eq!(duty(&tree, ch), 1_000_000);
    }
    assert!(
        matches!(out.set_thrusts([1.0; 4]), Err(HwError::State(_))),
        "disarmed: refused"
    );
    assert_eq!(duty(&tree, 0), 1_000_000, "nothing written while disarmed");
    let e = out.arm().unwrap_err();
    assert!(e.to_string().contains("arm_delay_ms"), "{e}");
    drop(out);
    c.arm_delay_ms = 0.0;
    let mut out = EscOutputs::open(&c, d.path(), &s).unwrap();
    out.arm().unwrap();
    assert_eq!(out.state(), ArmState::Armed);
    for ch in 0..4 {
        assert_eq!(duty(&tree, ch), 1_100_000, "idle");
    }
    // Curve [0,1100] [6,1550] [12,2000]: 3 N -> 1325 µs, 9 N -> 1775, 0 -> 1100, 15 -> 2000 (clamped).
    let a = out.set_thrusts([3.0, 9.0, 0.0, 15.0]).unwrap();
    assert_eq!(a.saturated, [false, false, false, true]);
    assert_eq!(
        [
            duty(&tree, 0),
            duty(&tree, 1),
            duty(&tree, 2),
            duty(&tree, 3)
        ],
        [1_325_000, 1_775_000, 1_100_000, 2_000_000]
    );
    // A NaN never reaches a motor: all go to the safe pulse and the outputs disarm.
    assert!(out.set_thrusts([3.0, f64::NAN, 3.0, 3.0]).is_err());
    assert_eq!(out.state(), ArmState::Disarmed);
    for ch in 0..4 {
        assert_eq!(duty(&tree, ch), 1_000_000);
    }
    out.arm().unwrap();
    out.set_thrusts([6.0; 4]).unwrap();
    assert_eq!(duty(&tree, 2), 1_550_000);
    out.failsafe().unwrap();
    assert_eq!(duty(&tree, 2), 1_000_000);
    out.arm().unwrap();
    out.set_thrusts([6.0; 4]).unwrap();
    drop(out); // process exit / SIGTERM path
    for ch in 0..4 {
        assert_eq!(duty(&tree, ch), 1_000_000, "safe pulse after drop");
        assert_eq!(
            tree.pwm_attr(0, ch, "enable"),
            "1",
            "still driven (ESC sees throttle zero)"
        );
    }
    assert_eq!(
        tree.pwm_attr(0, 4, "enable"),
        "",
        "unmapped channel untouched"
    );
}

#[test]
fn refusing_or_missing_pwm_channels_are_errors_naming_the_path() {
    let d = tempfile::tempdir().unwrap();
    let tree = EmulatedTree::new(d.path()).unwrap();
    let c = pwm_cfg(EscProtocol::Pwm, 400.0);
    let e = EscOutputs::open(&c, d.path(), &EmulatedSysfs::new()).unwrap_err();
    assert!(
        matches!(e, HwError::Missing { .. }) && e.to_string().contains("pwmchip0"),
        "{e}"
    );
    tree.add_pwm_chip(0, 3).unwrap();
    let e = EscOutputs::open(&c, d.path(), &EmulatedSysfs::new()).unwrap_err();
    assert!(
        e.to_string().contains("motors[3].channel") && e.to_string().contains("npwm"),
        "{e}"
    );
    let d = tempfile::tempdir().unwrap();
    let tree = EmulatedTree::new(d.path()).unwrap();
    tree.add_pwm_chip(0, 4).unwrap();
    let s = EmulatedSysfs::new();
    s.write(&d.path().join("sys/class/pwm/pwmchip0/export"), b"2")
        .unwrap();
    s.refuse(&tree.pwm_dir(0, 2).join("period"));
    let e = EscOutputs::open(&c, d.path(), &s).unwrap_err();
    match &e {
        HwError::Write { path, value, .. } => {
            assert!(path.ends_with("pwm2/period"), "{e}");
            assert_eq!(value, "2500000");
        }
        other => panic!("{other}"),
    }
    // A channel that starts refusing after arming: the command fails and the others go safe.
    let d = tempfile::tempdir().unwrap();
    let tree = EmulatedTree::new(d.path()).unwrap();
    tree.add_pwm_chip(0, 4).unwrap();
    let s = EmulatedSysfs::new();
    let mut out = EscOutputs::open(&c, d.path(), &s).unwrap();
    out.arm().unwrap();
    out.set_thrusts([6.0; 4]).unwrap();
    s.refuse(&tree.pwm_dir(0, 1).join("duty_cycle"));
    let e = out.set_thrusts([3.0; 4]).unwrap_err();
    assert!(e.to_string().contains("pwm1/duty_cycle"), "{e}");
    assert_eq!(out.state(), ArmState::Disarmed);
    for ch in [0, 2, 3] {
        assert_eq!(duty(&tree, ch), 1_000_000, "ch {ch} safe");
    }
}

#[test]
fn hardware_file_parses_and_bad_values_name_the_field() {
    let d = tempfile::tempdir().unwrap();
    let good = r#"
[io.linux]
device_root = "/"
[io.linux.imu]
device = "iio:device0"
axes = ["+x", "-y", "-z"]
[io.linux.pwm]
protocol = "pwm"
rate_hz = 400.0
min_us = 1000.0
idle_us = 1100.0
max_us = 1900.0
thrust_curve = [[0.0, 1100.0], [12.0, 1900.0]]
motors = [{ chip = 0, channel = 0 }, { chip = 0, channel = 1 }, { chip = 1, channel = 0 }, { chip = 1, channel = 1 }]
"#;
    let p = d.path().join("hw.toml");
    std::fs::write(&p, good).unwrap();
    let c = kestrel_hw::load_hardware_file(&p).unwrap();
    assert_eq!(c.pwm.period_ns(), 2_500_000);
    assert_eq!(c.imu.buffer_length, 64);
    assert!((c.pwm.motor_test_limit_us() - 1180.0).abs() < 1e-9);
    for (from, to, field) in [
        ("rate_hz = 400.0", "rate_hz = 600.0", "io.linux.pwm.rate_hz"),
        ("max_us = 1900.0", "max_us = 1050.0", "io.linux.pwm.max_us"),
        ("\"-y\"", "\"-q\"", "io.linux.imu.axes[1]"),
        ("\"-z\"", "\"-x\"", "io.linux.imu.axes[2]"),
        (
            "device = \"iio:device0\"",
            "device = \"imu0\"",
            "io.linux.imu.device",
        ),
        (
            "[12.0, 1900.0]",
            "[12.0, 1000.0]",
            "io.linux.pwm.thrust_curve[1]",
        ),
        (
            "{ chip = 1, channel = 1 }",
            "{ chip = 0, channel = 1 }",
            "io.linux.pwm.motors[3]",
        ),
        ("{ chip = 1, channel = 1 }]", "]", "io.linux.pwm.motors"),
        ("rate_hz = 400.0", "rate_hz = 400.0\nrate = 1", "rate"),
    ] {
        let text = good.replace(from, to);
        assert_ne!(text, good, "{from}");
        std::fs::write(&p, &text).unwrap();
        let e = kestrel_hw::load_hardware_file(&p).unwrap_err().to_string();
        assert!(e.contains(field) && e.contains("hw.toml"), "{field}: {e}");
    }
}

#[test]
fn the_shipped_example_hardware_file_is_valid() {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../deploy/hardware/example.hw.toml");
    let c = kestrel_hw::load_hardware_file(&p).unwrap();
    assert_eq!(c.imu.device, "iio:device0");
    assert_eq!(c.pwm.motors.len(), 4);
    assert_eq!(c.pwm.period_ns(), 2_500_000);
}
