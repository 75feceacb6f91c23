//! Seeded config fuzzing through the real `kestrel sim` binary (issue 18).
//!
//! Every value of every `config/*.toml` is mutated, one at a time: a number (or one
//! element of a number array) becomes `nan`, `inf`, `-inf`, `1e300`, `-1e300`,
//! `1e-300`, `0`, `-1`, or a string (wrong type); the key's line is deleted (missing)
//! or written twice (duplicated); or the line is broken (not TOML). Each mutant is run
//! as `kestrel sim --config MUTANT --out DIR --duration-s 0.3 --no-plot` with a
//! timeout, and must either
//!
//! - be **refused**: exit 2, no panic, the error printed once (one `error:` line), and
//!   stderr naming the mutated key (`table.key`); a refusal by the stability gate (the
//!   config is valid but `kestrel certify` finds it unstable as deployed) also exits 2
//!   and is counted separately; or
//! - **fly**: exit 0 with every number of `trajectory.csv` finite and the final state
//!   of `summary.json` finite.
//!
//! Never a panic, a hang (timeout), another exit code, or exit 0 with a non-finite
//! number. By default a seeded, stratified sample of [`DEFAULT_CASES`] mutants runs
//! (every mutation kind and every config file appear); `KESTREL_FUZZ_CASES=N` runs N
//! (`all` for every mutant, about 2000), `KESTREL_FUZZ_SEED=S` changes the sample.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// Mutants run by default (a few seconds on two cores).
const DEFAULT_CASES: usize = 48;
/// Default sample seed.
const DEFAULT_SEED: u64 = 0x6b65_7374_7265_6c18;
/// Simulated seconds per mutant (`--duration-s`).
const DURATION_S: &str = "0.3";
/// Wall-clock limit per mutant; generous for a loaded CI machine (a 0.3 s sim takes
/// well under a second).
const CASE_TIMEOUT: Duration = Duration::from_secs(60);

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// target/<profile>/kestrel, next to this test's target/<profile>/deps/ directory.
fn kestrel_bin() -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    let profile_dir = exe.parent().and_then(Path::parent).unwrap();
    let bin = profile_dir.join(format!("kestrel{}", std::env::consts::EXE_SUFFIX));
    assert!(
        bin.exists(),
        "{} not found: build it first (`cargo build -p kestrel`)",
        bin.display()
    );
    bin
}

/// SplitMix64: a tiny seeded generator (no dependency; reproducible across platforms).
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    fn below(&mut self, n: usize) -> usize {
        (self.next() % n as u64) as usize
    }

    fn shuffle<T>(&mut self, v: &mut [T]) {
        for i in (1..v.len()).rev() {
            v.swap(i, self.below(i + 1));
        }
    }
}

/// One `key = value` line of a config file.
#[derive(Debug, Clone)]
struct Entry {
    /// Line index in the file.
    line: usize,
    /// Dotted key, e.g. `imu.rate_hz`.
    key: String,
    /// The key as written on the line (without the table).
    bare: String,
    /// The value text (comment stripped).
    value: String,
}

/// The `key = value` lines of a TOML file with single-line values (as in config/).
fn entries(text: &str) -> Vec<Entry> {
    let mut table = String::new();
    let mut out = Vec::new();
    for (i, raw) in text.lines().enumerate() {
        let code = strip_comment(raw).trim();
        if code.is_empty() {
            continue;
        }
        if code.starts_with('[') {
            table = code
                .trim_matches(|c| c == '[' || c == ']')
                .trim()
                .to_string();
            continue;
        }
        let Some((k, v)) = code.split_once('=') else {
            continue;
        };
        let bare = k.trim().to_string();
        let key = if table.is_empty() {
            bare.clone()
        } else {
            format!("{table}.{bare}")
        };
        out.push(Entry {
            line: i,
            key,
            bare,
            value: v.trim().to_string(),
        });
    }
    out
}

/// `line` without a trailing `# comment` (no `#` inside the strings of config/).
fn strip_comment(line: &str) -> &str {
    match line.find('#') {
        Some(i) if !line[..i].contains('"') || line[..i].matches('"').count().is_multiple_of(2) => {
            &line[..i]
        }
        _ => line,
    }
}

fn is_number(v: &str) -> bool {
    v.replace('_', "").parse::<f64>().is_ok()
}

/// What is done to one key.
#[derive(Debug, Clone, PartialEq)]
enum Mutation {
    /// The value (or array element `index`) becomes `text`.
    Value { index: Option<usize>, text: String },
    /// The line is deleted.
    Missing,
    /// The line is written twice.
    Duplicated,
    /// The `=` of the line is removed (not TOML).
    Broken,
}

impl Mutation {
    fn kind(&self) -> String {
        match self {
            Mutation::Value { text, .. } => format!("value {text}"),
            Mutation::Missing => "missing".into(),
            Mutation::Duplicated => "duplicated".into(),
            Mutation::Broken => "broken".into(),
        }
    }
}

const NUMBERS: [&str; 8] = ["nan", "inf", "-inf", "1e300", "-1e300", "1e-300", "0", "-1"];
const WRONG_TYPE: &str = "\"fuzz\"";

#[derive(Debug, Clone)]
struct Case {
    file: String,
    entry: Entry,
    mutation: Mutation,
    /// Mutation kind (`value nan`, ..., `wrong type`, `missing`, `duplicated`, `broken`).
    kind: String,
}

impl Case {
    fn describe(&self) -> String {
        let at = match &self.mutation {
            Mutation::Value { index: Some(i), .. } => format!("[{i}]"),
            _ => String::new(),
        };
        format!("{}: {}{} {}", self.file, self.entry.key, at, self.kind)
    }

    fn apply(&self, text: &str) -> String {
        let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
        let e = &self.entry;
        let line = lines[e.line].clone();
        match &self.mutation {
            Mutation::Value { index, text } => {
                let value = match index {
                    None => text.clone(),
                    Some(i) => {
                        let inner = e.value.trim_start_matches('[').trim_end_matches(']');
                        let mut items: Vec<String> =
                            inner.split(',').map(|s| s.trim().to_string()).collect();
                        items[*i] = text.clone();
                        format!("[{}]", items.join(", "))
                    }
                };
                lines[e.line] = format!("{} = {value}", e.bare);
            }
            Mutation::Missing => lines[e.line] = String::new(),
            Mutation::Duplicated => lines[e.line] = format!("{line}\n{line}"),
            Mutation::Broken => lines[e.line] = line.replacen('=', " ", 1),
        }
        let mut out = lines.join("\n");
        out.push('\n');
        out
    }
}

/// Every mutant of every config file, grouped by (mutation kind, file).
fn all_cases() -> Vec<Vec<Case>> {
    let dir = repo().join("config");
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().and_then(|e| e.to_str()) == Some("toml"))
        .collect();
    files.sort();
    assert!(files.len() >= 3, "config/ has {} files", files.len());
    let mut groups: std::collections::BTreeMap<(String, String), Vec<Case>> = Default::default();
    for path in files {
        let file = path.file_name().unwrap().to_string_lossy().into_owned();
        let text = std::fs::read_to_string(&path).unwrap();
        for entry in entries(&text) {
            let mut muts = vec![Mutation::Missing, Mutation::Duplicated, Mutation::Broken];
            let v = entry.value.as_str();
            let array_len = (v.starts_with('[') && v.ends_with(']'))
                .then(|| {
                    let inner = &v[1..v.len() - 1];
                    let items: Vec<&str> = inner.split(',').map(str::trim).collect();
                    items.iter().all(|s| is_number(s)).then_some(items.len())
                })
                .flatten();
            let indices: Vec<Option<usize>> = match array_len {
                Some(n) if n > 0 => (0..n).map(Some).collect(),
                _ if is_number(v) => vec![None],
                _ => vec![],
            };
            for index in &indices {
                for n in NUMBERS {
                    muts.push(Mutation::Value {
                        index: *index,
                        text: n.to_string(),
                    });
                }
            }
            // Wrong type for every key (a string where a number/bool/enum is expected,
            // a number where a string is expected).
            let wrong = if v.starts_with('"') {
                "1.5"
            } else {
                WRONG_TYPE
            };
            muts.push(Mutation::Value {
                index: None,
                text: wrong.to_string(),
            });
            for mutation in muts {
                let kind = match &mutation {
                    Mutation::Value { text, .. } if text == WRONG_TYPE || text == "1.5" => {
                        "wrong type".to_string()
                    }
                    m => m.kind(),
                };
                groups
                    .entry((kind.clone(), file.clone()))
                    .or_default()
                    .push(Case {
                        file: file.clone(),
                        entry: entry.clone(),
                        mutation,
                        kind,
                    });
            }
        }
    }
    groups.into_values().collect()
}

/// The sample to run: the mutants of each (kind, file) group shuffled, then taken
/// round-robin across the groups, so that a sample of at least 36 (12 kinds x 3
/// files) has every kind on every file; the shuffle picks the keys.
fn sample(seed: u64, count: Option<usize>) -> (Vec<Case>, usize) {
    let mut rng = Rng(seed);
    let mut groups = all_cases();
    let total: usize = groups.iter().map(Vec::len).sum();
    // At least one mutant of every (kind, file) group, however many files config/ holds.
    let count = count.map(|c| c.max(groups.len()));
    for g in &mut groups {
        rng.shuffle(g);
    }
    let mut out = Vec::new();
    let mut round = 0;
    while out.len() < count.unwrap_or(total).min(total) {
        for g in &groups {
            if let Some(c) = g.get(round) {
                out.push(c.clone());
            }
        }
        round += 1;
    }
    out.truncate(count.unwrap_or(total).min(total));
    (out, total)
}

#[derive(Debug, PartialEq)]
enum Outcome {
    Refused,
    RefusedByGate,
    Flew,
}

/// Runs one mutant; `Err` describes a violation.
fn run_case(bin: &Path, case: &Case) -> Result<Outcome, String> {
    let src = std::fs::read_to_string(repo().join("config").join(&case.file)).unwrap();
    let tmp = tempfile::tempdir().unwrap();
    let cfg = tmp.path().join("mutant.toml");
    std::fs::write(&cfg, case.apply(&src)).unwrap();
    let out = tmp.path().join("out");
    let stdout_path = tmp.path().join("stdout");
    let stderr_path = tmp.path().join("stderr");
    let mut child = Command::new(bin)
        .args(["sim", "--no-plot", "--duration-s", DURATION_S, "--config"])
        .arg(&cfg)
        .arg("--out")
        .arg(&out)
        .env_remove("RUST_BACKTRACE")
        .env_remove("RUST_LOG")
        .stdin(Stdio::null())
        .stdout(std::fs::File::create(&stdout_path).unwrap())
        .stderr(std::fs::File::create(&stderr_path).unwrap())
        .spawn()
        .unwrap();
    let start = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if start.elapsed() > CASE_TIMEOUT {
            let _ = child.kill();
            let _ = child.wait();
            return Err(format!("hang: no exit within {CASE_TIMEOUT:?}"));
        }
        std::thread::sleep(Duration::from_millis(5));
    };
    let stdout = std::fs::read_to_string(&stdout_path).unwrap_or_default();
    let stderr = std::fs::read_to_string(&stderr_path).unwrap_or_default();
    let said = || {
        format!(
            "exit {:?}\nstdout:\n{stdout}\nstderr:\n{stderr}",
            status.code()
        )
    };
    if stderr.contains("panicked") {
        return Err(format!("panic: {}", said()));
    }
    match status.code() {
        Some(2) => {
            let error_lines = stderr.lines().filter(|l| l.starts_with("error:")).count();
            if error_lines != 1 {
                return Err(format!(
                    "the error is printed {error_lines} times: {}",
                    said()
                ));
            }
            if stdout.contains("certify: unstable_as_deployed")
                && stderr.contains("unstable as deployed")
            {
                return Ok(Outcome::RefusedByGate);
            }
            if !stderr.contains(&case.entry.key) {
                return Err(format!(
                    "refused without naming {}: {}",
                    case.entry.key,
                    said()
                ));
            }
            if out.exists() {
                return Err(format!("refused but wrote {}", out.display()));
            }
            Ok(Outcome::Refused)
        }
        Some(0) => {
            check_finite_outputs(&out).map_err(|e| format!("{e}: {}", said()))?;
            Ok(Outcome::Flew)
        }
        _ => Err(format!("unexpected exit: {}", said())),
    }
}

/// Columns of trajectory.csv that are documented as NaN until the first setpoint
/// (φd, θd, ψd) or the first command (T, Γ) arrives (`kestrel_nodes::record`).
const NAN_UNTIL_FIRST: [&str; 7] = [
    "phid_deg",
    "thetad_deg",
    "psid_deg",
    "thrust_n",
    "gamma1_nm",
    "gamma2_nm",
    "gamma3_nm",
];

/// Every number of trajectory.csv finite (the setpoint/command columns may be NaN only
/// before their first value, never after one); summary.json's final state and final
/// error present and finite (serde_json writes a NaN as `null`).
fn check_finite_outputs(out: &Path) -> Result<(), String> {
    let csv = std::fs::read_to_string(out.join("trajectory.csv"))
        .map_err(|e| format!("no trajectory.csv: {e}"))?;
    let mut lines = csv.lines();
    let header: Vec<&str> = lines
        .next()
        .ok_or("empty trajectory.csv")?
        .split(',')
        .collect();
    let mut seen = vec![false; header.len()];
    let mut rows = 0;
    for (i, line) in lines.enumerate() {
        let cells: Vec<&str> = line.split(',').collect();
        if cells.len() != header.len() {
            return Err(format!("trajectory.csv row {i} has {} cells", cells.len()));
        }
        for (c, cell) in cells.iter().enumerate() {
            let col = header[c];
            match cell.trim().parse::<f64>() {
                Ok(v) if v.is_finite() => seen[c] = true,
                Ok(v) if v.is_nan() && !seen[c] && NAN_UNTIL_FIRST.contains(&col) => {}
                _ => {
                    return Err(format!(
                        "trajectory.csv row {i} column {col} = {cell:?} is not a finite number"
                    ));
                }
            }
        }
        rows += 1;
    }
    if rows == 0 {
        return Err("trajectory.csv has no rows".into());
    }
    let text = std::fs::read_to_string(out.join("summary.json"))
        .map_err(|e| format!("no summary.json: {e}"))?;
    let j: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| format!("summary.json: {e}"))?;
    let finite = |v: &serde_json::Value| v.as_f64().is_some_and(f64::is_finite);
    if !finite(&j["final_position_error_norm_m"]) || !finite(&j["duration_s"]) {
        return Err(format!("summary.json has a non-finite final error: {text}"));
    }
    let state = j["final_state"]
        .as_object()
        .ok_or_else(|| format!("summary.json has no final_state: {text}"))?;
    fn all_finite(v: &serde_json::Value) -> bool {
        match v {
            serde_json::Value::Number(n) => n.as_f64().is_some_and(f64::is_finite),
            serde_json::Value::Array(a) => a.iter().all(all_finite),
            serde_json::Value::Object(o) => o.values().all(all_finite),
            serde_json::Value::Bool(_) => true,
            _ => false,
        }
    }
    if !state.values().all(all_finite) {
        return Err(format!("summary.json final_state is not finite: {text}"));
    }
    Ok(())
}

#[test]
fn the_mutant_parser_sees_every_key() {
    // The fuzzer's own line parser must agree with TOML on which keys a file has.
    for (file, text) in ["paper.toml", "sitl.toml", "x4flyer.toml"].map(|f| {
        (
            f,
            std::fs::read_to_string(repo().join("config").join(f)).unwrap(),
        )
    }) {
        let keys: Vec<String> = entries(&text).into_iter().map(|e| e.key).collect();
        assert!(keys.len() >= 30, "{file}: only {} keys", keys.len());
        for k in [
            "vehicle.mass_kg",
            "attitude.epsilon",
            "plant.step_hz",
            "scenario.initial_position_m",
        ] {
            assert!(keys.iter().any(|x| x == k), "{file}: {k} not found");
        }
        // An unmutated file is valid, so every refusal below is the mutation's doing.
        kestrel_config::parse(&text, file).unwrap();
    }
}

#[test]
fn mutated_configs_are_refused_naming_the_field_or_fly_finite() {
    let seed = std::env::var("KESTREL_FUZZ_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(DEFAULT_SEED);
    let count = match std::env::var("KESTREL_FUZZ_CASES").ok().as_deref() {
        Some("all") => None,
        Some(n) => Some(n.parse().expect("KESTREL_FUZZ_CASES: a number or `all`")),
        None => Some(DEFAULT_CASES),
    };
    let (cases, total) = sample(seed, count);
    let bin = kestrel_bin();
    let workers = std::thread::available_parallelism()
        .map_or(2, |n| n.get())
        .clamp(1, 4);
    let next = std::sync::atomic::AtomicUsize::new(0);
    let results: std::sync::Mutex<Vec<(usize, Result<Outcome, String>)>> = Default::default();
    let wall = Instant::now();
    std::thread::scope(|s| {
        for _ in 0..workers {
            s.spawn(|| {
                loop {
                    let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    let Some(case) = cases.get(i) else { break };
                    let r = run_case(&bin, case);
                    results.lock().unwrap().push((i, r));
                }
            });
        }
    });
    let mut results = results.into_inner().unwrap();
    results.sort_by_key(|(i, _)| *i);
    let mut counts = [0usize; 3];
    let mut failures = Vec::new();
    for (i, r) in &results {
        match r {
            Ok(Outcome::Refused) => counts[0] += 1,
            Ok(Outcome::RefusedByGate) => counts[1] += 1,
            Ok(Outcome::Flew) => counts[2] += 1,
            Err(e) => failures.push(format!("{}\n  {e}", cases[*i].describe())),
        }
    }
    let kinds: std::collections::BTreeSet<&str> = cases.iter().map(|c| c.kind.as_str()).collect();
    let files: std::collections::BTreeSet<&str> = cases.iter().map(|c| c.file.as_str()).collect();
    eprintln!(
        "config fuzz: seed {seed}, {} of {total} mutants ({} kinds, {} files) in {:.1} s on {workers} workers: {} refused naming the field, {} refused by the stability gate, {} flew with a finite state, {} violations",
        cases.len(),
        kinds.len(),
        files.len(),
        wall.elapsed().as_secs_f64(),
        counts[0],
        counts[1],
        counts[2],
        failures.len()
    );
    assert!(
        failures.is_empty(),
        "{} of {} mutants violated the contract (seed {seed}):\n{}",
        failures.len(),
        cases.len(),
        failures.join("\n")
    );
    if cases.len() >= 36 {
        // The stratified sample covers every kind of mutation on every file.
        assert_eq!(kinds.len(), 12, "{kinds:?}");
        assert!(files.len() >= 3, "{files:?}");
    }
}
