//! Own test binary: mlockall affects the whole process.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use kestrel_rt::{RtOutcome, RtSettings, apply};

#[test]
fn mlockall_is_applied_or_refused_with_a_fix() {
    let r = apply(&RtSettings {
        rt_priority: None,
        cpu: None,
        mlockall: true,
        nice: None,
    });
    match &r.mlockall {
        RtOutcome::Applied => assert!(r.all_applied()),
        RtOutcome::Refused(x) => {
            assert!(x.errno.is_some());
            assert!(x.fix.contains("mlockall = false"), "{}", x.fix);
        }
        RtOutcome::NotRequested => panic!("requested mlockall reported as not requested"),
    }
    assert_eq!(r.rt_priority, RtOutcome::NotRequested);
}
