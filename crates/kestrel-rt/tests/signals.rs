//! Own test binary: raising SIGTERM affects the whole process.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use kestrel_rt::ShutdownFlag;

#[test]
fn sigterm_sets_the_shutdown_flag() {
    let flag = ShutdownFlag::install().unwrap();
    assert!(!flag.is_set());
    // raise() delivers synchronously to the calling thread before returning.
    signal_hook::low_level::raise(signal_hook::consts::SIGTERM).unwrap();
    assert!(flag.is_set());
    // The process is still alive (the first signal only sets the flag).
    assert!(kestrel_rt::process_alive(std::process::id()));
}
