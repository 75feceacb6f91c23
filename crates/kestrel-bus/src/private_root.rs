//! Private per-instance root directory for iceoryx2's files (issue 9).
//!
//! iceoryx2 keeps its node and service files (and its event sockets) under a
//! root path, `/tmp/iceoryx2/` by default, and reuses an existing directory
//! without checking who owns it: a local user who creates it first could squat
//! on the stack's files. Kestrel therefore gives every instance its own root
//! directory ([`default_root_dir`], or the configured one) and checks it with
//! [`prepare_private_root`] before iceoryx2 touches it.
//!
//! # Rules (what [`prepare_private_root`] accepts)
//! - The path is absolute and its last component is not a symbolic link.
//! - Missing components are created with mode `0700` (owner only).
//! - The directory itself is owned by the effective user and grants **no**
//!   access at all to group or others (`mode & 0o077 == 0`). Kestrel refuses
//!   group/other read and execute too, not only write: everything iceoryx2
//!   puts there is for this user only, and a strict `0700` is the simplest rule
//!   an operator can check (`ls -ld`).
//! - Every ancestor directory (of the canonical path) is owned by root or by
//!   the effective user and is not writable by group or others unless it has
//!   the sticky bit (like `/tmp`): otherwise its owner, or anyone who may
//!   write it, could rename the root directory away and put their own in its
//!   place.
//!
//! What stays outside this directory is iceoryx2's POSIX shared memory in
//! `/dev/shm` (data segments `0600`, and the 16-byte global management
//! segment, which iceoryx2 creates `0666` on purpose); see
//! [`global_mgmt_segment_path`] and SECURITY.md at the repository root.

use std::ffi::CStr;
use std::fmt;
use std::os::unix::fs::{DirBuilderExt, MetadataExt};
use std::path::{Path, PathBuf};

/// Parent of the per-instance root directories when Kestrel runs as root.
pub const ROOT_USER_BASE: &str = "/run/kestrel";

/// Directory under `/dev/shm` where Linux keeps POSIX shared memory.
pub const SHM_DIR: &str = "/dev/shm";

/// A file owner: numeric uid and, when the password database knows it, the
/// user name.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Owner {
    /// Numeric user id.
    pub uid: u32,
    /// User name from the password database, if any.
    pub name: Option<String>,
}

impl Owner {
    /// The owner with uid `uid`, its name looked up with `getpwuid_r`.
    pub fn from_uid(uid: u32) -> Self {
        Self {
            uid,
            name: user_name(uid),
        }
    }

    /// The effective user of this process.
    pub fn current() -> Self {
        Self::from_uid(effective_uid())
    }

    /// The name if known, else the uid as text (for shell commands in fixes).
    pub fn name_or_uid(&self) -> String {
        self.name.clone().unwrap_or_else(|| self.uid.to_string())
    }
}

impl fmt::Display for Owner {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match &self.name {
            Some(n) => write!(f, "uid {} ({n})", self.uid),
            None => write!(f, "uid {} (no user name)", self.uid),
        }
    }
}

/// Why [`prepare_private_root`] refused or failed. Every message names the
/// path, and for ownership/mode problems its owner, its mode and the fix.
#[derive(Debug, thiserror::Error)]
pub enum RootDirError {
    /// The path is relative.
    #[error(
        "kestrel root directory {path:?} must be an absolute path (e.g. /run/kestrel/<instance>)"
    )]
    NotAbsolute {
        /// The rejected path.
        path: PathBuf,
    },
    /// A missing component could not be created.
    #[error("cannot create kestrel root directory {path:?} (mode 0700): {source}")]
    Create {
        /// The directory.
        path: PathBuf,
        /// OS error.
        source: std::io::Error,
    },
    /// `stat`/`realpath` failed on the path or one of its ancestors.
    #[error("cannot inspect {path:?} (kestrel root directory or one of its parents): {source}")]
    Inspect {
        /// The path that could not be inspected.
        path: PathBuf,
        /// OS error.
        source: std::io::Error,
    },
    /// The last component is a symbolic link.
    #[error(
        "kestrel root directory {path:?} is a symbolic link; Kestrel does not follow it: remove it (`rm {path:?}`) or configure the real directory"
    )]
    Symlink {
        /// The link.
        path: PathBuf,
    },
    /// The path exists and is not a directory.
    #[error(
        "kestrel root directory {path:?} exists but is not a directory: remove it or configure another path"
    )]
    NotADirectory {
        /// The path.
        path: PathBuf,
    },
    /// The directory is owned by another user.
    #[error(
        "kestrel root directory {path:?} is owned by {owner} (mode {mode:04o}) but Kestrel runs as {expected}: another user may have created it to squat on the stack's files; remove it (`rm -r {path:?}`, Kestrel recreates it 0700) or, if it is yours, `chown {fix_user} {path:?} && chmod 700 {path:?}`"
    )]
    WrongOwner {
        /// The directory.
        path: PathBuf,
        /// Who owns it.
        owner: Owner,
        /// Who Kestrel runs as.
        expected: Owner,
        /// Its permission bits.
        mode: u32,
        /// User name (or uid) for the `chown` fix.
        fix_user: String,
    },
    /// The directory grants group or others some access.
    #[error(
        "kestrel root directory {path:?} (owner {owner}) has mode {mode:04o}: group or others have access, Kestrel requires 0700 (owner only): `chmod 700 {path:?}`, or remove it and Kestrel recreates it 0700"
    )]
    TooOpen {
        /// The directory.
        path: PathBuf,
        /// Its owner (the current user).
        owner: Owner,
        /// Its permission bits.
        mode: u32,
    },
    /// An ancestor could let another user replace the root directory.
    #[error(
        "parent directory {path:?} of kestrel root directory {root:?} is owned by {owner} with mode {mode:04o}: only root or {expected} may own it and it must not be writable by group/others (unless sticky, like /tmp); fix it (`chown root {path:?} && chmod go-w {path:?}`) or configure a root directory elsewhere"
    )]
    UnsafeAncestor {
        /// The root directory being prepared.
        root: PathBuf,
        /// The unsafe ancestor.
        path: PathBuf,
        /// Its owner.
        owner: Owner,
        /// Who Kestrel runs as.
        expected: Owner,
        /// Its permission bits.
        mode: u32,
    },
}

/// The effective uid of this process (`geteuid(2)`).
pub fn effective_uid() -> u32 {
    // SAFETY: geteuid has no preconditions and cannot fail.
    unsafe { libc::geteuid() }
}

/// Default private root directory of `instance` (absolute path):
/// - running as root: `/run/kestrel/<instance>` ([`ROOT_USER_BASE`]);
/// - otherwise `$XDG_RUNTIME_DIR/kestrel/<instance>` when `XDG_RUNTIME_DIR`
///   is set to an absolute path;
/// - otherwise `/tmp/kestrel-<euid>/<instance>` (created 0700 and checked like
///   any other root directory, so a squatted `/tmp/kestrel-<euid>` is refused);
/// - and when that choice's parent (`/run`, `$XDG_RUNTIME_DIR`, `/tmp`) is not
///   a RAM file system (tmpfs/ramfs) but `/dev/shm` is:
///   `/dev/shm/kestrel-<euid>/<instance>`, checked like the `/tmp` one.
///   iceoryx2 `fsync`s each of its ~165 small node and service files per
///   flight; on a disk that costs ≈ 12 ms each (measured on an ext4 `/run`:
///   lockstep start-up 0.23 s, on tmpfs 0.06 s).
///
/// `instance` must be a valid bus instance name (`[A-Za-z0-9_-]`, checked by
/// [`crate::Bus::open`] before it calls this).
pub fn default_root_dir(instance: &str) -> PathBuf {
    let euid = effective_uid();
    let xdg = std::env::var_os("XDG_RUNTIME_DIR").map(PathBuf::from);
    default_root_dir_for(instance, euid, xdg.as_deref(), on_ram_fs)
}

fn default_root_dir_for(
    instance: &str,
    euid: u32,
    xdg: Option<&Path>,
    on_ram: impl Fn(&Path) -> bool,
) -> PathBuf {
    let (parent, dir) = if euid == 0 {
        (
            PathBuf::from("/run"),
            Path::new(ROOT_USER_BASE).join(instance),
        )
    } else {
        match xdg {
            Some(x) if x.is_absolute() => (x.to_path_buf(), x.join("kestrel").join(instance)),
            _ => (
                PathBuf::from("/tmp"),
                PathBuf::from(format!("/tmp/kestrel-{euid}")).join(instance),
            ),
        }
    };
    if !on_ram(&parent) && on_ram(Path::new(SHM_DIR)) {
        return Path::new(SHM_DIR)
            .join(format!("kestrel-{euid}"))
            .join(instance);
    }
    dir
}

/// Whether `path` is on a RAM file system (tmpfs or ramfs, `statfs(2)`);
/// `false` when it cannot be told.
pub fn on_ram_fs(path: &Path) -> bool {
    const TMPFS_MAGIC: i64 = 0x0102_1994;
    const RAMFS_MAGIC: i64 = 0x8584_58f6;
    let Ok(c) = std::ffi::CString::new(path.as_os_str().as_encoded_bytes()) else {
        return false;
    };
    // SAFETY: `c` is a valid NUL-terminated path and `st` a writable statfs
    // that statfs(2) fills; nothing is kept past the call.
    let mut st: libc::statfs = unsafe { std::mem::zeroed() };
    // SAFETY: as above.
    let rc = unsafe { libc::statfs(c.as_ptr(), &mut st) };
    rc == 0 && matches!(st.f_type as i64, TMPFS_MAGIC | RAMFS_MAGIC)
}

/// Create (missing components with mode `0700`) and check the private root
/// directory `path` by the rules in the [module docs](self). Returns its
/// canonical path, which is what Kestrel hands to iceoryx2.
///
/// Refuses, with an error naming path, owner, mode and fix: a relative path,
/// a symbolic link, a non-directory, a directory owned by another user or
/// with any group/other permission bit, and an unsafe ancestor.
pub fn prepare_private_root(path: &Path) -> Result<PathBuf, RootDirError> {
    if !path.is_absolute() {
        return Err(RootDirError::NotAbsolute {
            path: path.to_path_buf(),
        });
    }
    match std::fs::symlink_metadata(path) {
        Ok(_) => {}
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            std::fs::DirBuilder::new()
                .recursive(true)
                .mode(0o700)
                .create(path)
                .map_err(|source| RootDirError::Create {
                    path: path.to_path_buf(),
                    source,
                })?;
        }
        Err(source) => {
            return Err(RootDirError::Inspect {
                path: path.to_path_buf(),
                source,
            });
        }
    }
    let meta = std::fs::symlink_metadata(path).map_err(|source| RootDirError::Inspect {
        path: path.to_path_buf(),
        source,
    })?;
    if meta.file_type().is_symlink() {
        return Err(RootDirError::Symlink {
            path: path.to_path_buf(),
        });
    }
    if !meta.is_dir() {
        return Err(RootDirError::NotADirectory {
            path: path.to_path_buf(),
        });
    }
    let euid = effective_uid();
    let mode = meta.mode() & 0o7777;
    if meta.uid() != euid {
        let expected = Owner::from_uid(euid);
        return Err(RootDirError::WrongOwner {
            path: path.to_path_buf(),
            owner: Owner::from_uid(meta.uid()),
            fix_user: expected.name_or_uid(),
            expected,
            mode,
        });
    }
    if mode & 0o077 != 0 {
        return Err(RootDirError::TooOpen {
            path: path.to_path_buf(),
            owner: Owner::from_uid(meta.uid()),
            mode,
        });
    }
    let canonical = std::fs::canonicalize(path).map_err(|source| RootDirError::Inspect {
        path: path.to_path_buf(),
        source,
    })?;
    for ancestor in canonical.ancestors().skip(1) {
        let m = std::fs::metadata(ancestor).map_err(|source| RootDirError::Inspect {
            path: ancestor.to_path_buf(),
            source,
        })?;
        let amode = m.mode() & 0o7777;
        let owner_ok = m.uid() == 0 || m.uid() == euid;
        let sticky = amode & 0o1000 != 0;
        let write_ok = amode & 0o022 == 0 || sticky;
        if !owner_ok || !write_ok {
            return Err(RootDirError::UnsafeAncestor {
                root: path.to_path_buf(),
                path: ancestor.to_path_buf(),
                owner: Owner::from_uid(m.uid()),
                expected: Owner::from_uid(euid),
                mode: amode,
            });
        }
    }
    Ok(canonical)
}

/// Path of iceoryx2's global management segment of the instance with file
/// prefix `prefix` (`kestrel_<instance>_`), if it exists: the file in
/// `/dev/shm` named `<prefix><40 hex digits>_node.<version>.global_mgmt`.
///
/// It holds iceoryx2's node counter (8-byte version word + 4-byte counter),
/// is used only while a node is being created, and iceoryx2 creates it with
/// mode `0666`: any local user can write it. See SECURITY.md.
pub fn global_mgmt_segment_path(prefix: &str) -> Option<PathBuf> {
    let entries = std::fs::read_dir(SHM_DIR).ok()?;
    for entry in entries.flatten() {
        let name = entry.file_name();
        let Some(name) = name.to_str() else { continue };
        if is_global_mgmt_name(name, prefix) {
            return Some(entry.path());
        }
    }
    None
}

fn is_global_mgmt_name(name: &str, prefix: &str) -> bool {
    let Some(rest) = name.strip_prefix(prefix) else {
        return false;
    };
    let Some(tail) = rest.strip_suffix(".global_mgmt") else {
        return false;
    };
    let (hash, version) = match tail.split_once("_node.") {
        Some(v) => v,
        None => return false,
    };
    hash.len() == 40
        && hash.bytes().all(|b| b.is_ascii_hexdigit())
        && !version.is_empty()
        && version.bytes().all(|b| b.is_ascii_digit() || b == b'_')
}

/// User name of `uid` from the password database (`getpwuid_r`), if any.
fn user_name(uid: u32) -> Option<String> {
    let mut buf = vec![0 as libc::c_char; 4096];
    // SAFETY: passwd is plain old data; all-zero is a valid (empty) value.
    let mut pwd: libc::passwd = unsafe { std::mem::zeroed() };
    let mut result: *mut libc::passwd = std::ptr::null_mut();
    // SAFETY: every pointer is valid for the call and `buf.len()` is the real
    // length of `buf`; getpwuid_r writes only into `pwd` and `buf`.
    let rc = unsafe { libc::getpwuid_r(uid, &mut pwd, buf.as_mut_ptr(), buf.len(), &mut result) };
    if rc != 0 || result.is_null() || pwd.pw_name.is_null() {
        return None;
    }
    // SAFETY: on success pw_name points to a NUL-terminated string in `buf`,
    // which is still alive here.
    let name = unsafe { CStr::from_ptr(pwd.pw_name) };
    Some(name.to_string_lossy().into_owned())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::fs::PermissionsExt;

    #[test]
    fn default_root_dir_choices() {
        let all_ram = |_: &Path| true;
        assert_eq!(
            default_root_dir_for("k1", 0, Some(Path::new("/run/user/0")), all_ram),
            PathBuf::from("/run/kestrel/k1")
        );
        assert_eq!(
            default_root_dir_for("k1", 1000, Some(Path::new("/run/user/1000")), all_ram),
            PathBuf::from("/run/user/1000/kestrel/k1")
        );
        assert_eq!(
            default_root_dir_for("k1", 1000, None, all_ram),
            PathBuf::from("/tmp/kestrel-1000/k1")
        );
        assert_eq!(
            default_root_dir_for("k1", 1000, Some(Path::new("relative")), all_ram),
            PathBuf::from("/tmp/kestrel-1000/k1")
        );
        // A parent on disk: /dev/shm when that is a RAM file system.
        let shm_only = |p: &Path| p == Path::new(SHM_DIR);
        assert_eq!(
            default_root_dir_for("k1", 0, None, shm_only),
            PathBuf::from("/dev/shm/kestrel-0/k1")
        );
        assert_eq!(
            default_root_dir_for("k1", 1000, Some(Path::new("/run/user/1000")), shm_only),
            PathBuf::from("/dev/shm/kestrel-1000/k1")
        );
        // Nothing on RAM: the usual choice.
        let none = |_: &Path| false;
        assert_eq!(
            default_root_dir_for("k1", 0, None, none),
            PathBuf::from("/run/kestrel/k1")
        );
        assert!(default_root_dir("x").is_absolute());
        assert!(default_root_dir("x").ends_with("x"));
    }

    /// The kernel's own answer (statfs) for the file systems every Linux
    /// host has: /proc is not a RAM file system; /dev/shm is tmpfs where
    /// /proc/mounts says so.
    #[test]
    fn ram_fs_detection_agrees_with_proc_mounts() {
        assert!(!on_ram_fs(Path::new("/proc")));
        assert!(!on_ram_fs(Path::new("/no/such/dir")));
        let mounts = std::fs::read_to_string("/proc/mounts").unwrap_or_default();
        let shm_is_tmpfs = mounts.lines().any(|l| {
            let f: Vec<&str> = l.split_whitespace().collect();
            f.len() > 2 && f[1] == SHM_DIR && f[2] == "tmpfs"
        });
        assert_eq!(on_ram_fs(Path::new(SHM_DIR)), shm_is_tmpfs);
    }

    #[test]
    fn creates_missing_dirs_0700_and_accepts_them_again() {
        let t = std::env::temp_dir().join(format!("kestrel_pr_{}", std::process::id()));
        let dir = t.join("a").join("b");
        let got = prepare_private_root(&dir).unwrap();
        assert_eq!(got, std::fs::canonicalize(&dir).unwrap());
        for d in [&t, &t.join("a"), &dir] {
            let m = std::fs::metadata(d).unwrap();
            assert_eq!(m.mode() & 0o077, 0, "{d:?} mode {:o}", m.mode());
            assert_eq!(m.uid(), effective_uid());
        }
        assert_eq!(prepare_private_root(&dir).unwrap(), got);
        std::fs::remove_dir_all(&t).unwrap();
    }

    #[test]
    fn refuses_relative_symlink_file_and_open_modes() {
        assert!(matches!(
            prepare_private_root(Path::new("rel/dir")),
            Err(RootDirError::NotAbsolute { .. })
        ));
        let t = tempdir_0700("modes");
        let file = t.join("f");
        std::fs::write(&file, b"").unwrap();
        assert!(matches!(
            prepare_private_root(&file),
            Err(RootDirError::NotADirectory { .. })
        ));
        let real = t.join("real");
        prepare_private_root(&real).unwrap();
        let link = t.join("link");
        std::os::unix::fs::symlink(&real, &link).unwrap();
        assert!(matches!(
            prepare_private_root(&link),
            Err(RootDirError::Symlink { .. })
        ));
        for mode in [0o777, 0o750, 0o705, 0o720, 0o701] {
            std::fs::set_permissions(&real, std::fs::Permissions::from_mode(mode)).unwrap();
            let err = prepare_private_root(&real).unwrap_err();
            assert!(matches!(err, RootDirError::TooOpen { mode: m, .. } if m == mode));
            let text = err.to_string();
            assert!(text.contains(&format!("{mode:04o}")), "{text}");
            assert!(text.contains(&format!("{real:?}")), "{text}");
            assert!(text.contains("chmod 700"), "{text}");
            assert!(text.contains(&format!("uid {}", effective_uid())), "{text}");
        }
        std::fs::set_permissions(&real, std::fs::Permissions::from_mode(0o700)).unwrap();
        prepare_private_root(&real).unwrap();
        std::fs::remove_dir_all(&t).unwrap();
    }

    #[test]
    fn refuses_a_group_writable_parent_without_sticky_bit() {
        let t = tempdir_0700("parent");
        let parent = t.join("p");
        std::fs::create_dir(&parent).unwrap();
        std::fs::set_permissions(&parent, std::fs::Permissions::from_mode(0o777)).unwrap();
        let err = prepare_private_root(&parent.join("root")).unwrap_err();
        assert!(
            matches!(&err, RootDirError::UnsafeAncestor { path, mode: 0o777, .. } if *path == parent),
            "{err}"
        );
        std::fs::set_permissions(&parent, std::fs::Permissions::from_mode(0o1777)).unwrap();
        prepare_private_root(&parent.join("root")).unwrap();
        std::fs::remove_dir_all(&t).unwrap();
    }

    #[test]
    fn global_mgmt_names() {
        let h = "9204dd183d1c4d8e1ff592a30766ffa6765aa8b5";
        let ok = format!("kestrel_a_{h}_node.0_10_0.global_mgmt");
        assert!(is_global_mgmt_name(&ok, "kestrel_a_"));
        // Another instance whose name starts with ours is not ours.
        let other = format!("kestrel_a_b_{h}_node.0_10_0.global_mgmt");
        assert!(!is_global_mgmt_name(&other, "kestrel_a_"));
        assert!(!is_global_mgmt_name(
            &format!("kestrel_a_{h}_x.data"),
            "kestrel_a_"
        ));
    }

    #[test]
    fn owner_display_names_root() {
        let o = Owner::from_uid(0);
        assert_eq!(o.name.as_deref(), Some("root"));
        assert_eq!(o.to_string(), "uid 0 (root)");
    }

    fn tempdir_0700(tag: &str) -> PathBuf {
        let t = std::env::temp_dir().join(format!("kestrel_pr_{tag}_{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&t);
        prepare_private_root(&t).unwrap()
    }
}
