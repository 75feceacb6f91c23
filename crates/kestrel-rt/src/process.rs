//! Small process helpers for a supervisor (the launcher) and its children.

pub use libc::{SIGINT, SIGKILL, SIGTERM};

/// `true` if a process with id `pid` exists (`kill(pid, 0)` succeeds, or
/// fails with `EPERM`: it exists but belongs to someone else). A zombie (exited
/// child not yet reaped) still counts as alive: a supervisor should reap its
/// children with `std::process::Child::try_wait`. `pid` 0 or above `i32::MAX`
/// is never alive (those would address process groups).
pub fn process_alive(pid: u32) -> bool {
    let Ok(p) = libc::pid_t::try_from(pid) else {
        return false;
    };
    if p <= 0 {
        return false;
    }
    // SAFETY: kill with signal 0 only checks for existence/permission.
    let rc = unsafe { libc::kill(p, 0) };
    rc == 0 || std::io::Error::last_os_error().raw_os_error() == Some(libc::EPERM)
}

/// Send `signal` (e.g. [`SIGTERM`]) to process `pid`. Errors as the OS reports
/// them (`ESRCH`: no such process). `pid` 0 or above `i32::MAX` is refused
/// with `EINVAL` (it would signal a process group).
pub fn signal_process(pid: u32, signal: i32) -> std::io::Result<()> {
    let p = libc::pid_t::try_from(pid)
        .ok()
        .filter(|p| *p > 0)
        .ok_or_else(|| std::io::Error::from_raw_os_error(libc::EINVAL))?;
    // SAFETY: plain syscall with checked arguments.
    if unsafe { libc::kill(p, signal) } == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

/// Send `signal` to every process of process group `pgid` (`killpg`).
/// Spawn children with `std::os::unix::process::CommandExt::process_group(0)`
/// so each child leads its own group (its pgid is its pid) and this reaches
/// it and anything it forked. `pgid` must be > 1 (`EINVAL` otherwise: 0 would
/// be the caller's own group, 1 is init's).
pub fn kill_process_group(pgid: u32, signal: i32) -> std::io::Result<()> {
    let g = libc::pid_t::try_from(pgid)
        .ok()
        .filter(|g| *g > 1)
        .ok_or_else(|| std::io::Error::from_raw_os_error(libc::EINVAL))?;
    // SAFETY: plain syscall with checked arguments.
    if unsafe { libc::killpg(g, signal) } == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

/// Ask the kernel to send `signal` to the calling process when its parent
/// dies (`prctl(PR_SET_PDEATHSIG)`), so flight processes do not outlive a
/// crashed launcher. Call it early in the child; note that it fires when the
/// parent *thread* that forked exits.
pub fn set_parent_death_signal(signal: i32) -> std::io::Result<()> {
    // SAFETY: PR_SET_PDEATHSIG takes a signal number; no pointers involved.
    let rc = unsafe { libc::prctl(libc::PR_SET_PDEATHSIG, signal as libc::c_ulong, 0, 0, 0) };
    if rc == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::process::CommandExt;

    #[test]
    fn self_is_alive_and_bad_pids_are_not() {
        assert!(process_alive(std::process::id()));
        assert!(!process_alive(0));
        assert!(!process_alive(u32::MAX));
        assert!(signal_process(0, 0).is_err());
        assert!(kill_process_group(1, 0).is_err());
        assert!(kill_process_group(0, 0).is_err());
    }

    #[test]
    fn group_kill_stops_a_child() {
        let mut child = std::process::Command::new("sleep")
            .arg("30")
            .process_group(0)
            .spawn()
            .unwrap();
        let pid = child.id();
        assert!(process_alive(pid));
        kill_process_group(pid, SIGTERM).unwrap();
        let status = child.wait().unwrap();
        assert!(!status.success());
        // Reaped: now really gone.
        assert!(!process_alive(pid));
        assert!(signal_process(pid, 0).is_err());
    }
}
