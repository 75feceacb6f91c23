//! A cache of the certificate search's ε* for the pre-flight gate
//! ([`super::gate`], [`super::gate_begin`]).
//!
//! The search ([`super::epsilon_star`]: 24 Nelder–Mead starts, ~0.1 s on two
//! cores) is a pure function of the configuration and of the code that runs
//! it, and the gate runs it before every `kestrel fly` / `kestrel sim`. Its
//! result is kept in one small file per (executable, configuration): the
//! key is this executable's path, size and modification time plus the whole
//! parsed configuration, written out in full in the file and compared in
//! full on reading, so a rebuilt `kestrel` or any changed key (even one the
//! search does not read) searches again — except two keys that only name or
//! bound a run and that neither the search nor the gate reads:
//! `stack.instance` (the shared-memory namespace, unique per run for tests
//! and `kestrel bench`) and `scenario.duration_s` (`--duration-s`). A file that cannot be read, has
//! another key or is damaged is a miss; a cache that cannot be written is
//! no cache (the gate never fails because of it). `kestrel certify` always
//! searches.
//!
//! Folder: `$KESTREL_CACHE_DIR` (empty: no cache), else
//! `$XDG_CACHE_HOME/kestrel`, else `$HOME/.cache/kestrel`. At most
//! [`MAX_ENTRIES`] files are kept (the oldest go first).

use kestrel_config::StackConfig;
use std::hash::{Hash, Hasher};
use std::path::{Path, PathBuf};

/// First line of a cache file.
const MAGIC: &str = "kestrel epsilon* cache v1";
/// Cache files kept at most (~3 kB each).
pub const MAX_ENTRIES: usize = 64;
/// Suffix of the cache files.
const SUFFIX: &str = ".eps";

/// The cache folder (see the module docs); `None`: no caching.
pub fn dir() -> Option<PathBuf> {
    if let Some(d) = std::env::var_os("KESTREL_CACHE_DIR") {
        return (!d.is_empty()).then(|| PathBuf::from(d));
    }
    if let Some(d) = std::env::var_os("XDG_CACHE_HOME").filter(|d| !d.is_empty()) {
        return Some(PathBuf::from(d).join("kestrel"));
    }
    std::env::var_os("HOME")
        .filter(|d| !d.is_empty())
        .map(|h| PathBuf::from(h).join(".cache").join("kestrel"))
}

/// What the search's result depends on: this executable and the
/// configuration, without the run's instance name and duration (see the
/// module docs).
fn key(cfg: &StackConfig) -> Option<String> {
    let mut cfg = cfg.clone();
    cfg.stack.instance.clear();
    cfg.scenario.duration_s = 0.0;
    let exe = std::env::current_exe().ok()?;
    let meta = std::fs::metadata(&exe).ok()?;
    let mtime = meta
        .modified()
        .ok()?
        .duration_since(std::time::UNIX_EPOCH)
        .ok()?
        .as_nanos();
    Some(format!(
        "exe {} {} {mtime}\nconfig {cfg:?}",
        exe.display(),
        meta.len()
    ))
}

fn file_for(dir: &Path, key: &str) -> PathBuf {
    let mut h = std::collections::hash_map::DefaultHasher::new();
    key.hash(&mut h);
    dir.join(format!("{:016x}{SUFFIX}", h.finish()))
}

/// ε* of `cfg`: read from the cache in `dir` if it holds it for this very
/// key, else `search(cfg)` (then stored). Returns the value and whether it
/// came from the cache.
pub fn epsilon_star_in(
    dir: Option<&Path>,
    cfg: &StackConfig,
    search: impl FnOnce(&StackConfig) -> f64,
) -> (f64, bool) {
    let (Some(dir), Some(key)) = (dir, key(cfg)) else {
        return (search(cfg), false);
    };
    let path = file_for(dir, &key);
    if let Some(v) = read(&path, &key) {
        return (v, true);
    }
    let v = search(cfg);
    store(dir, &path, &key, v);
    (v, false)
}

/// The value in `path` if the file is whole and holds `key`.
fn read(path: &Path, key: &str) -> Option<f64> {
    let text = std::fs::read_to_string(path).ok()?;
    let rest = text.strip_prefix(MAGIC)?.strip_prefix('\n')?;
    let (bits, stored_key) = rest.split_once('\n')?;
    if stored_key != key || bits.len() != 16 {
        return None;
    }
    u64::from_str_radix(bits, 16).ok().map(f64::from_bits)
}

/// Write the entry atomically (temporary file, rename), then keep at most
/// [`MAX_ENTRIES`]. Errors are ignored: no cache.
fn store(dir: &Path, path: &Path, key: &str, v: f64) {
    if std::fs::create_dir_all(dir).is_err() {
        return;
    }
    let tmp = path.with_extension(format!("tmp{}", std::process::id()));
    let text = format!("{MAGIC}\n{:016x}\n{key}", v.to_bits());
    if std::fs::write(&tmp, text).is_err() || std::fs::rename(&tmp, path).is_err() {
        let _ = std::fs::remove_file(&tmp);
        return;
    }
    prune(dir);
}

/// Remove the oldest cache files beyond [`MAX_ENTRIES`].
fn prune(dir: &Path) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    let mut files: Vec<(std::time::SystemTime, PathBuf)> = entries
        .filter_map(Result::ok)
        .filter(|e| e.file_name().to_string_lossy().ends_with(SUFFIX))
        .filter_map(|e| Some((e.metadata().ok()?.modified().ok()?, e.path())))
        .collect();
    if files.len() <= MAX_ENTRIES {
        return;
    }
    files.sort();
    for (_, p) in &files[..files.len() - MAX_ENTRIES] {
        let _ = std::fs::remove_file(p);
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    const PAPER: &str = include_str!(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../config/paper.toml"
    ));

    fn paper() -> StackConfig {
        kestrel_config::parse(PAPER, "paper.toml").unwrap()
    }

    #[test]
    fn a_second_lookup_reads_the_value_the_search_returned() {
        let tmp = tempfile::tempdir().unwrap();
        let cfg = paper();
        let mut calls = 0;
        let (a, hit_a) = epsilon_star_in(Some(tmp.path()), &cfg, |_| {
            calls += 1;
            2.0127e-4_f64.next_up()
        });
        let (b, hit_b) = epsilon_star_in(Some(tmp.path()), &cfg, |_| {
            calls += 1;
            1.0
        });
        assert_eq!((hit_a, hit_b, calls), (false, true, 1));
        assert_eq!(a.to_bits(), b.to_bits(), "the value is kept bit for bit");
    }

    #[test]
    fn another_configuration_or_a_damaged_file_searches_again() {
        let tmp = tempfile::tempdir().unwrap();
        let cfg = paper();
        let _ = epsilon_star_in(Some(tmp.path()), &cfg, |_| 0.5);
        let mut other = cfg.clone();
        other.position.kx = 0.11;
        assert_eq!(
            epsilon_star_in(Some(tmp.path()), &other, |_| 0.25),
            (0.25, false)
        );
        // Damage every entry: a miss, then a fresh entry.
        for e in std::fs::read_dir(tmp.path()).unwrap() {
            let p = e.unwrap().path();
            let text = std::fs::read_to_string(&p).unwrap();
            std::fs::write(&p, &text[..text.len() / 2]).unwrap();
        }
        assert_eq!(
            epsilon_star_in(Some(tmp.path()), &cfg, |_| 0.75),
            (0.75, false)
        );
        assert_eq!(
            epsilon_star_in(Some(tmp.path()), &cfg, |_| 9.0),
            (0.75, true)
        );
    }

    #[test]
    fn the_instance_name_and_the_duration_do_not_change_the_key() {
        let tmp = tempfile::tempdir().unwrap();
        let cfg = paper();
        let _ = epsilon_star_in(Some(tmp.path()), &cfg, |_| 0.5);
        let mut run = cfg.clone();
        run.stack.instance = "kbench-1234-0".into();
        run.scenario.duration_s = 7.5;
        assert_eq!(
            epsilon_star_in(Some(tmp.path()), &run, |_| 9.0),
            (0.5, true)
        );
        // Anything else the search may read still misses: the initial state.
        run.scenario.initial_position_m[0] += 0.25;
        assert_eq!(
            epsilon_star_in(Some(tmp.path()), &run, |_| 0.25),
            (0.25, false)
        );
    }

    #[test]
    fn no_folder_or_an_unwritable_one_is_no_cache() {
        let cfg = paper();
        assert_eq!(epsilon_star_in(None, &cfg, |_| 0.5), (0.5, false));
        let tmp = tempfile::tempdir().unwrap();
        let file = tmp.path().join("a-file");
        std::fs::write(&file, "x").unwrap();
        // A folder that cannot be created (its parent is a file).
        let bad = file.join("cache");
        assert_eq!(epsilon_star_in(Some(&bad), &cfg, |_| 0.5), (0.5, false));
        assert_eq!(epsilon_star_in(Some(&bad), &cfg, |_| 0.6), (0.6, false));
    }

    #[test]
    fn at_most_max_entries_are_kept() {
        let tmp = tempfile::tempdir().unwrap();
        let mut cfg = paper();
        for i in 0..MAX_ENTRIES + 5 {
            cfg.position.kx = 0.1 + i as f64 * 1e-3;
            let _ = epsilon_star_in(Some(tmp.path()), &cfg, |_| 0.5);
        }
        let n = std::fs::read_dir(tmp.path()).unwrap().count();
        assert_eq!(n, MAX_ENTRIES);
    }
}
