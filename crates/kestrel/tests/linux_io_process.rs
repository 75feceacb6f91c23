//! The io process with `[io] backend = "linux"` (`kestrel process io`, as a systemd unit
//! starts it) against an emulated sysfs/devfs tree of plain files (the channels exported
//! first through the kernel-rule checker, as the kernel would create them): it opens the
//! devices (IIO buffer enabled, every motor at the safe pulse), holds on the stand, and on
//! SIGTERM puts the safe pulse on every motor and disables the IIO buffer before it exits;
//! a missing IMU device ends it at start with an error naming the path, motors safe.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common_hw;
use common_hw::*;
use kestrel_hw::emulated::{EmulatedSysfs, EmulatedTree, mpu6050_channels};
use kestrel_hw::sysfs::Sysfs;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

fn tree(root: &Path) -> EmulatedTree {
    let t = EmulatedTree::new(root).unwrap();
    t.add_iio_device(
        0,
        "mpu6050",
        &mpu6050_channels(),
        &[("anglvel", "0.001064724"), ("accel", "0.004788403")],
    )
    .unwrap();
    t.add_pwm_chip(0, 4).unwrap();
    let s = EmulatedSysfs::new();
    for ch in 0..4 {
        s.write(
            &t.root().join("sys/class/pwm/pwmchip0/export"),
            ch.to_string().as_bytes(),
        )
        .unwrap();
    }
    t
}

/// deploy/hardware/board.toml on the tree at `root`, its own bus instance, no RT settings
/// (the test runs unprivileged), a 60 s arming timeout.
fn config(dir: &Path, root: &Path, device: &str) -> std::path::PathBuf {
    let text = std::fs::read_to_string(workspace_file("deploy/hardware/board.toml"))
        .unwrap()
        .replace(
            "device_root = \"/\"",
            &format!("device_root = \"{}\"", root.display()),
        )
        .replace(
            "device = \"iio:device0\"",
            &format!("device = \"{device}\""),
        )
        .replace(
            "instance = \"kestrel-board\"",
            &format!(
                "instance = \"kestrel-linuxio-{}-{device}\"\narm_timeout_s = 60.0",
                std::process::id()
            )
            .replace(':', "-"),
        )
        .replace("rt_priority = 80", "")
        .replace("mlockall = true", "mlockall = false")
        .replace("arm_delay_ms = 3000.0", "arm_delay_ms = 0.0");
    let p = dir.join("board.toml");
    std::fs::write(&p, text).unwrap();
    p
}

fn spawn_io(cfg: &Path) -> Child {
    Command::new(env!("CARGO_BIN_EXE_kestrel"))
        .args(["process", "io", "--config"])
        .arg(cfg)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

fn wait_exit(child: &mut Child, limit: Duration) -> std::process::ExitStatus {
    let deadline = Instant::now() + limit;
    loop {
        if let Some(s) = child.try_wait().unwrap() {
            return s;
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            panic!("io did not exit within {limit:?}");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn stderr_of(child: &mut Child) -> String {
    let mut s = String::new();
    use std::io::Read;
    child.stderr.take().unwrap().read_to_string(&mut s).unwrap();
    s
}

#[test]
fn io_process_opens_the_devices_and_puts_the_safe_pulse_back_on_sigterm() {
    let d = tempfile::tempdir().unwrap();
    let root = d.path().join("root");
    let t = tree(&root);
    let cfg = config(d.path(), &root, "iio:device0");
    let mut child = spawn_io(&cfg);
    let iio_enable = t.iio_dir(0).join("buffer/enable");
    let read = |p: &Path| {
        std::fs::read_to_string(p)
            .unwrap_or_default()
            .trim()
            .to_string()
    };
    // Bounded wait until io has opened the devices.
    let deadline = Instant::now() + Duration::from_secs(30);
    while !(read(&iio_enable) == "1"
        && (0..4).all(|ch| t.pwm_attr(0, ch, "enable") == "1")
        && (0..4).all(|ch| t.pwm_attr(0, ch, "duty_cycle") == "1000000"))
    {
        if let Some(s) = child.try_wait().unwrap() {
            panic!("io exited early ({s}): {}", stderr_of(&mut child));
        }
        assert!(Instant::now() < deadline, "io never opened the devices");
        std::thread::sleep(Duration::from_millis(20));
    }
    for ch in 0..4 {
        assert_eq!(t.pwm_attr(0, ch, "period"), "2500000");
    }
    assert_eq!(read(&t.iio_dir(0).join("scan_elements/in_temp_en")), "0");
    assert_eq!(read(&t.iio_dir(0).join("scan_elements/in_accel_x_en")), "1");
    assert_eq!(
        read(&t.iio_dir(0).join("current_timestamp_clock")),
        "monotonic"
    );
    // A pulse left on the channels (as after a flight): SIGTERM must replace it.
    for ch in 0..4 {
        std::fs::write(t.pwm_dir(0, ch).join("duty_cycle"), "1500000\n").unwrap();
    }
    let pid = child.id().to_string();
    assert!(
        Command::new("kill")
            .args(["-TERM", &pid])
            .status()
            .unwrap()
            .success()
    );
    let status = wait_exit(&mut child, Duration::from_secs(20));
    let err = stderr_of(&mut child);
    eprintln!("io after SIGTERM: {status}; stderr: {err}");
    assert!(!err.contains("panicked"), "{err}");
    for ch in 0..4 {
        assert_eq!(
            t.pwm_attr(0, ch, "duty_cycle"),
            "1000000",
            "ch {ch} ({status}): {err}"
        );
    }
    assert_eq!(read(&iio_enable), "0", "IIO buffer left enabled: {err}");
}

#[test]
fn io_process_with_a_missing_imu_ends_at_start_naming_the_path() {
    let d = tempfile::tempdir().unwrap();
    let root = d.path().join("root");
    let t = tree(&root);
    let cfg = config(d.path(), &root, "iio:device3");
    let mut child = spawn_io(&cfg);
    let status = wait_exit(&mut child, Duration::from_secs(30));
    let err = stderr_of(&mut child);
    eprintln!("io with a missing IMU: {status}; stderr: {err}");
    assert!(!status.success(), "{err}");
    assert!(
        err.contains("iio:device3") && err.contains("IIO device directory not found"),
        "{err}"
    );
    assert!(!err.contains("panicked"), "{err}");
    for ch in 0..4 {
        assert_eq!(t.pwm_attr(0, ch, "duty_cycle"), "1000000");
    }
}

/// The stack config's own `[io.linux]` serves `preflight` (no `--hardware`: the IMU and PWM
/// items are checked on the tree, go) and `install` (no `--hardware`: io's unit still gets
/// the `ExecStopPost=` safe pulse, reading a copy of the stack config that `motor-test
/// --safe --hardware` accepts).
#[test]
fn preflight_and_install_take_io_linux_from_the_stack_config() {
    let d = tempfile::tempdir().unwrap();
    let root = d.path().join("root");
    let _t = tree(&root);
    let cfg = config(d.path(), &root, "iio:device0");
    let bin = env!("CARGO_BIN_EXE_kestrel");
    let out = Command::new(bin)
        .args(["preflight", "--json", "-", "--config"])
        .arg(&cfg)
        .output()
        .unwrap();
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
        panic!("{e}: {}", String::from_utf8_lossy(&out.stderr));
    });
    for id in ["imu_device", "pwm_channels"] {
        let item = json["items"]
            .as_array()
            .unwrap()
            .iter()
            .find(|i| i["id"] == id)
            .unwrap_or_else(|| panic!("{id} missing: {json}"));
        assert_eq!(item["status"], "go", "{item}");
    }
    let prefix = d.path().join("image");
    let out = Command::new(bin)
        .args(["install", "--systemd", "--config"])
        .arg(&cfg)
        .arg("--prefix")
        .arg(&prefix)
        .args(["--bin", bin])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let units = prefix.join("etc/systemd/system");
    let io_unit: String = std::fs::read_dir(&units)
        .unwrap()
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with("kestrel-io@"))
        .flat_map(|e| {
            let p = e.path();
            if p.is_dir() {
                std::fs::read_dir(&p)
                    .unwrap()
                    .flatten()
                    .map(|f| std::fs::read_to_string(f.path()).unwrap())
                    .collect::<Vec<_>>()
            } else {
                vec![std::fs::read_to_string(&p).unwrap()]
            }
        })
        .collect();
    assert!(
        io_unit.contains("motor-test --hardware") && io_unit.contains("--safe"),
        "{io_unit}"
    );
    let hw_copy = std::fs::read_dir(prefix.join("etc/kestrel"))
        .unwrap()
        .flatten()
        .find(|e| e.file_name().to_string_lossy().ends_with(".hw.toml"))
        .unwrap()
        .path();
    // The copy is the stack config, and motor-test --safe takes its [io.linux].
    let out = Command::new(bin)
        .args(["motor-test", "--safe", "--hardware"])
        .arg(&hw_copy)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}
