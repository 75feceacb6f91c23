//! `kestrel preflight` on this machine: every line is checked against the values the
//! test reads itself from /proc and /sys (and its own syscalls), not against Kestrel's code.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common_hw;
use common_hw::*;
use serde_json::Value;
use std::os::unix::fs::PermissionsExt;
use std::path::Path;
use std::process::Command;

fn read(p: &str) -> Option<String> {
    std::fs::read_to_string(p)
        .ok()
        .map(|s| s.trim().to_string())
}

fn cpus(p: &str) -> Vec<u64> {
    let mut v = Vec::new();
    for part in read(p)
        .unwrap_or_default()
        .split(',')
        .filter(|s| !s.is_empty())
    {
        match part.split_once('-') {
            Some((a, b)) => v.extend(a.parse::<u64>().unwrap()..=b.parse::<u64>().unwrap()),
            None => v.push(part.parse().unwrap()),
        }
    }
    v
}

fn cap(bit: u32) -> bool {
    let s = std::fs::read_to_string("/proc/self/status").unwrap();
    let h = s
        .lines()
        .find_map(|l| l.strip_prefix("CapEff:"))
        .unwrap()
        .trim()
        .to_string();
    (u64::from_str_radix(&h, 16).unwrap() >> bit) & 1 == 1
}

fn rlimit(res: libc::__rlimit_resource_t) -> Option<u64> {
    let mut r = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    assert_eq!(unsafe { libc::getrlimit(res, &mut r) }, 0);
    (r.rlim_cur != libc::RLIM_INFINITY).then_some(r.rlim_cur)
}

fn fifo_allowed(prio: i32) -> bool {
    std::thread::spawn(move || {
        let p = libc::sched_param {
            sched_priority: prio,
        };
        unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &p) == 0 }
    })
    .join()
    .unwrap()
}

fn run(cfg: &Path, hw: Option<&Path>, json: &Path) -> (Option<i32>, String, Value) {
    let mut c = Command::new(env!("CARGO_BIN_EXE_kestrel"));
    c.args(["preflight", "--config"])
        .arg(cfg)
        .arg("--json")
        .arg(json);
    if let Some(h) = hw {
        c.arg("--hardware").arg(h);
    }
    let o = c.output().unwrap();
    let text = String::from_utf8_lossy(&o.stdout).into_owned();
    let v: Value = serde_json::from_str(&std::fs::read_to_string(json).unwrap()).unwrap();
    (o.status.code(), text, v)
}

fn item<'a>(v: &'a Value, id: &str) -> &'a Value {
    v["items"]
        .as_array()
        .unwrap()
        .iter()
        .find(|i| i["id"] == id)
        .unwrap_or_else(|| panic!("no item {id}"))
}

fn status(v: &Value, id: &str) -> String {
    item(v, id)["status"].as_str().unwrap().to_string()
}

fn go_if(ok: bool, required: bool) -> &'static str {
    match (ok, required) {
        (true, _) => "go",
        (false, true) => "no_go",
        (false, false) => "warn",
    }
}

#[test]
fn every_line_matches_this_machine() {
    let d = tempfile::tempdir().unwrap();
    let root = d.path().join("ipc");
    std::fs::create_dir(&root).unwrap();
    std::fs::set_permissions(&root, std::fs::Permissions::from_mode(0o700)).unwrap();
    // A free UDP port for the MAVLink listener (probe, release, then let preflight bind it).
    let port = std::net::UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let text = sitl_with(&format!(
        "[processes.io]\nrt_priority = 20\nmlockall = true\ncpu = 0\n\n[processes.attitude]\nrt_priority = 10\n\n[vision]\nsource = \"mavlink\"\n[vision.mavlink]\nbind = \"127.0.0.1:{port}\"\n"
    ))
    .replace("instance = \"kestrel-sitl\"", &format!("instance = \"kestrel-sitl\"\nroot_dir = \"{}\"", root.display()));
    let cfgp = d.path().join("f.toml");
    std::fs::write(&cfgp, &text).unwrap();
    let json = d.path().join("p.json");
    let (code, table, v) = run(&cfgp, None, &json);
    assert_eq!(v["schema"], "kestrel-preflight/1");

    // sched_fifo: CAP_SYS_NICE (23) or RLIMIT_RTPRIO >= 20, and a thread really gets FIFO 20.
    let sys_nice = cap(23);
    let rtprio = rlimit(libc::RLIMIT_RTPRIO);
    let fifo = (sys_nice || rtprio.is_none_or(|r| r >= 20)) && fifo_allowed(20);
    let it = item(&v, "sched_fifo");
    assert_eq!(it["values"]["max_priority"], 20);
    assert_eq!(it["values"]["cap_sys_nice"], sys_nice);
    assert_eq!(it["values"]["rlimit_rtprio"], serde_json::json!(rtprio));
    assert_eq!(status(&v, "sched_fifo"), go_if(fifo, true), "{it}");
    // memlock: CAP_IPC_LOCK (14) or an unlimited RLIMIT_MEMLOCK.
    let ml = rlimit(libc::RLIMIT_MEMLOCK);
    assert_eq!(
        item(&v, "memlock")["values"]["rlimit_memlock_bytes"],
        serde_json::json!(ml)
    );
    assert_eq!(status(&v, "memlock"), go_if(cap(14) || ml.is_none(), true));
    // sched_rt_runtime_us, as the file says (event waits: fine unless unreadable).
    let rt: i64 = read("/proc/sys/kernel/sched_rt_runtime_us")
        .unwrap()
        .parse()
        .unwrap();
    assert_eq!(
        item(&v, "rt_throttling")["values"]["sched_rt_runtime_us"],
        rt
    );
    assert!(
        item(&v, "rt_throttling")["found"]
            .as_str()
            .unwrap()
            .contains(&rt.to_string())
    );
    assert_eq!(status(&v, "rt_throttling"), "go");
    // cpu 0 is online; isolated iff in both isolated and nohz_full.
    let online = cpus("/sys/devices/system/cpu/online");
    let isolated = cpus("/sys/devices/system/cpu/isolated");
    let nohz = cpus("/sys/devices/system/cpu/nohz_full");
    assert_eq!(
        item(&v, "cpu_pins")["values"]["online"],
        serde_json::json!(online)
    );
    assert_eq!(status(&v, "cpu_pins"), go_if(online.contains(&0), true));
    assert_eq!(
        item(&v, "cpu_isolation")["values"]["isolated"],
        serde_json::json!(isolated)
    );
    assert_eq!(
        item(&v, "cpu_isolation")["values"]["nohz_full"],
        serde_json::json!(nohz)
    );
    assert_eq!(
        status(&v, "cpu_isolation"),
        go_if(isolated.contains(&0) && nohz.contains(&0), false)
    );
    let cmdline = read("/proc/cmdline").unwrap();
    let isolcpus = cmdline
        .split_whitespace()
        .find_map(|w| w.strip_prefix("isolcpus="));
    assert_eq!(
        item(&v, "cpu_isolation")["values"]["cmdline_isolcpus"],
        serde_json::json!(isolcpus)
    );
    // Governor of cpu 0 (the pinned one).
    let gov = read("/sys/devices/system/cpu/cpu0/cpufreq/scaling_governor");
    assert_eq!(
        item(&v, "cpu_governor")["values"]["governors"]["cpu0"],
        serde_json::json!(gov)
    );
    assert_eq!(
        status(&v, "cpu_governor"),
        go_if(gov.as_deref() == Some("performance"), false)
    );
    // CPU latency request (sitl.toml has none): a warning with the fix; the
    // effective constraint is the kernel's own (a native s32 in the device).
    let it = item(&v, "cpu_latency");
    assert_eq!(status(&v, "cpu_latency"), "warn", "{it}");
    assert_eq!(it["values"]["requested_us"], serde_json::Value::Null);
    let dev = std::fs::read("/dev/cpu_dma_latency").ok().and_then(|b| {
        b.get(..4)
            .map(|b| i32::from_ne_bytes([b[0], b[1], b[2], b[3]]))
    });
    assert_eq!(it["values"]["effective_us"], serde_json::json!(dev), "{it}");
    // Clock source.
    let cs = read("/sys/devices/system/clocksource/clocksource0/current_clocksource").unwrap();
    assert_eq!(item(&v, "clocksource")["values"]["current"], cs.as_str());
    let cs_ok = !matches!(cs.as_str(), "jiffies" | "hpet" | "acpi_pm");
    assert_eq!(
        status(&v, "clocksource"),
        go_if(cs_ok, cs != "hpet" && cs != "acpi_pm")
    );
    // Our 0700 root dir.
    assert_eq!(status(&v, "ipc_root"), "go");
    assert_eq!(item(&v, "ipc_root")["values"]["mode"], 0o700);
    // Certify: the verdict of the top-level analysis.
    let cfg = kestrel_config::parse(&text, "f.toml").unwrap();
    let (verdict, _, _) = kestrel::certify::verdict(&cfg).unwrap();
    assert_eq!(item(&v, "certify")["values"]["verdict"], verdict.as_str());
    assert_eq!(
        status(&v, "certify"),
        go_if(
            verdict != kestrel::certify::Verdict::UnstableAsDeployed,
            true
        )
    );
    assert_eq!(
        status(&v, "mavlink_ports"),
        "go",
        "{}",
        item(&v, "mavlink_ports")
    );
    assert_eq!(status(&v, "imu_device"), "skip");
    // Exit code and the table agree with the items.
    let all_go = v["items"]
        .as_array()
        .unwrap()
        .iter()
        .all(|i| i["status"] != "no_go");
    assert_eq!(v["go"], all_go);
    assert_eq!(code, Some(if all_go { 0 } else { 1 }));
    for i in v["items"].as_array().unwrap() {
        let id = i["id"].as_str().unwrap();
        let tag = match i["status"].as_str().unwrap() {
            "go" => "GO ",
            "no_go" => "NO-GO",
            "warn" => "WARN",
            _ => "SKIP",
        };
        assert!(
            table.lines().any(|l| l.contains(tag) && l.contains(id)),
            "{id} missing in\n{table}"
        );
        if i["status"] == "no_go" || i["status"] == "warn" {
            assert!(!i["fix"].as_str().unwrap().is_empty(), "{id} has no fix");
        }
    }
}

#[test]
fn no_go_items_fail_the_exit_code_and_say_the_fix() {
    let d = tempfile::tempdir().unwrap();
    let root = d.path().join("open");
    std::fs::create_dir(&root).unwrap();
    std::fs::set_permissions(&root, std::fs::Permissions::from_mode(0o755)).unwrap();
    let held = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let port = held.local_addr().unwrap().port();
    let text = sitl_with(&format!(
        "[processes.io]\ncpu = 1000\n\n[vision]\nsource = \"mavlink\"\n[vision.mavlink]\nbind = \"127.0.0.1:{port}\"\n"
    ))
    .replace("instance = \"kestrel-sitl\"", &format!("instance = \"kestrel-sitl\"\nroot_dir = \"{}\"", root.display()));
    let cfgp = d.path().join("f.toml");
    std::fs::write(&cfgp, &text).unwrap();
    // Hardware: an emulated tree with the IMU but only 3 PWM channels.
    let tree = kestrel_hw::emulated::EmulatedTree::new(&d.path().join("dev")).unwrap();
    tree.add_iio_device(
        0,
        "mpu6050",
        &kestrel_hw::emulated::mpu6050_channels(),
        &[("anglvel", "0.001"), ("accel", "0.001")],
    )
    .unwrap();
    tree.add_pwm_chip(0, 3).unwrap();
    let hwp = d.path().join("hw.toml");
    std::fs::write(&hwp, hw_file(tree.root(), 0.0)).unwrap();
    let json = d.path().join("p.json");
    let (code, _, v) = run(&cfgp, Some(&hwp), &json);
    assert_eq!(code, Some(1));
    assert_eq!(v["go"], false);
    for (id, needle) in [
        ("cpu_pins", "cpu 1000"),
        ("ipc_root", "0755"),
        ("mavlink_ports", &port.to_string()),
        ("pwm_channels", "npwm 3"),
    ] {
        assert_eq!(status(&v, id), "no_go", "{id}: {}", item(&v, id));
        assert!(
            item(&v, id)["found"].as_str().unwrap().contains(needle),
            "{id}: {}",
            item(&v, id)
        );
        assert!(!item(&v, id)["fix"].as_str().unwrap().is_empty());
    }
    assert_eq!(status(&v, "imu_device"), "go", "{}", item(&v, "imu_device"));
    // The missing IMU node is named.
    std::fs::remove_file(tree.root().join("dev/iio:device0")).unwrap();
    let (_, _, v) = run(&cfgp, Some(&hwp), &json);
    assert_eq!(status(&v, "imu_device"), "no_go");
    assert!(
        item(&v, "imu_device")["found"]
            .as_str()
            .unwrap()
            .contains("dev/iio:device0")
    );
    drop(held);
}

/// `[stack] cpu_dma_latency_us = 0`: the item is a go exactly when this
/// process can open the kernel's device for writing (what kestrel fly will
/// do), and says the requested value.
#[test]
fn a_requested_cpu_latency_is_go_when_the_device_is_writable() {
    let d = tempfile::tempdir().unwrap();
    let text = sitl_with("").replacen("[stack]\n", "[stack]\ncpu_dma_latency_us = 0\n", 1);
    assert!(text.contains("cpu_dma_latency_us = 0"), "sitl.toml changed");
    let cfgp = d.path().join("f.toml");
    std::fs::write(&cfgp, &text).unwrap();
    let (_, _, v) = run(&cfgp, None, &d.path().join("p.json"));
    let writable = std::fs::OpenOptions::new()
        .write(true)
        .open("/dev/cpu_dma_latency")
        .is_ok();
    let it = item(&v, "cpu_latency");
    assert_eq!(it["values"]["requested_us"], 0, "{it}");
    assert_eq!(it["values"]["writable"], writable, "{it}");
    assert_eq!(status(&v, "cpu_latency"), go_if(writable, false), "{it}");
}
