//! The kernel's CPU latency request (PM QoS, `/dev/cpu_dma_latency`).
//!
//! While a process holds `/dev/cpu_dma_latency` open with a value written to
//! it, no CPU enters an idle state whose exit latency exceeds that value (µs);
//! the request ends when the file is closed. 0 keeps the CPUs out of every idle
//! state but polling. This is what `cyclictest` does by default, and it is the
//! difference between its figures and a plain timer test: on the 2-vCPU VM
//! Kestrel is developed on, the mean wake-up lateness of a 2 ms absolute sleep
//! was 84–151 µs without the request and 32–51 µs with it (`cyclictest
//! --laptop` vs default, SCHED_OTHER and SCHED_FIFO 80, 2026-12-25).
//!
//! The file format (Documentation/power/pm_qos_interface.rst): write a
//! native-endian `s32` (or a hex string) to request; read 4 bytes: the
//! effective system-wide value (the minimum of all open requests; the
//! kernel's "no constraint" value is 2 000 000 000).

use std::fs::File;
use std::io::{Read, Write};
use std::path::{Path, PathBuf};

/// The device file of the CPU latency request.
pub const CPU_DMA_LATENCY_PATH: &str = "/dev/cpu_dma_latency";

/// Largest value accepted, µs (the kernel takes an `s32`; "no constraint" is
/// 2 000 000 000 µs). Above 1 s a request is meaningless.
pub const CPU_LATENCY_MAX_US: u32 = 1_000_000;

/// [`CpuLatencyRequest::hold`] failed.
#[derive(Debug, thiserror::Error)]
pub enum CpuLatencyError {
    /// The value is out of range.
    #[error(
        "cpu latency request of {us} µs is out of range (0..={CPU_LATENCY_MAX_US} µs; 0 = no idle states beyond polling)"
    )]
    OutOfRange {
        /// The requested value, µs.
        us: u32,
    },
    /// The device could not be opened for writing (usually: not root).
    #[error(
        "cannot open {path} for writing: {source} (needs root or write access to the device, e.g. a udev rule; or leave the request out)"
    )]
    Open {
        /// The device path.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// The value could not be written.
    #[error("cannot write the request to {path}: {source}")]
    Write {
        /// The device path.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
}

/// A held CPU latency request; dropping it (closing the file) ends it.
#[derive(Debug)]
pub struct CpuLatencyRequest {
    _file: File,
    us: u32,
}

impl CpuLatencyRequest {
    /// Request that no CPU sleeps in an idle state with an exit latency above
    /// `us` µs, for as long as the returned value lives.
    pub fn hold(us: u32) -> Result<Self, CpuLatencyError> {
        Self::hold_at(Path::new(CPU_DMA_LATENCY_PATH), us)
    }

    /// [`Self::hold`] on another device path (tests).
    pub fn hold_at(path: &Path, us: u32) -> Result<Self, CpuLatencyError> {
        if us > CPU_LATENCY_MAX_US {
            return Err(CpuLatencyError::OutOfRange { us });
        }
        let mut file = std::fs::OpenOptions::new()
            .write(true)
            .open(path)
            .map_err(|source| CpuLatencyError::Open {
                path: path.to_path_buf(),
                source,
            })?;
        // In range, so it fits an s32.
        let value = i32::try_from(us).unwrap_or(i32::MAX);
        file.write_all(&value.to_ne_bytes())
            .map_err(|source| CpuLatencyError::Write {
                path: path.to_path_buf(),
                source,
            })?;
        Ok(Self { _file: file, us })
    }

    /// The requested value, µs.
    pub fn us(&self) -> u32 {
        self.us
    }

    /// [`Self::hold`] for callers that carry on without it (the launcher,
    /// io, attitude, the bench): the request if held, and one line that says
    /// what happened — `"<us> µs held on /dev/cpu_dma_latency"` or `"<us> µs
    /// refused (<why and the fix>)"`.
    pub fn try_hold(us: u32) -> (Option<Self>, String) {
        match Self::hold(us) {
            Ok(r) => (Some(r), format!("{us} µs held on {CPU_DMA_LATENCY_PATH}")),
            Err(e) => (None, format!("{us} µs refused ({e})")),
        }
    }
}

/// The effective system-wide CPU latency constraint, µs (the minimum of all
/// open requests; 2 000 000 000 when there is none), read from
/// [`CPU_DMA_LATENCY_PATH`]. Reading needs the same access as writing.
pub fn effective_cpu_latency_us() -> std::io::Result<i64> {
    effective_cpu_latency_us_at(Path::new(CPU_DMA_LATENCY_PATH))
}

/// [`effective_cpu_latency_us`] of another device path (tests).
pub fn effective_cpu_latency_us_at(path: &Path) -> std::io::Result<i64> {
    let mut b = [0u8; 4];
    File::open(path)?.read_exact(&mut b)?;
    Ok(i64::from(i32::from_ne_bytes(b)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn out_of_range_is_refused_before_touching_the_device() {
        let e = CpuLatencyRequest::hold_at(Path::new("/nonexistent"), CPU_LATENCY_MAX_US + 1)
            .unwrap_err();
        assert!(matches!(e, CpuLatencyError::OutOfRange { .. }), "{e}");
        assert!(e.to_string().contains("0..=1000000"), "{e}");
    }

    #[test]
    fn a_missing_device_names_the_path_and_the_fix() {
        let e =
            CpuLatencyRequest::hold_at(Path::new("/nonexistent/cpu_dma_latency"), 0).unwrap_err();
        let s = e.to_string();
        assert!(s.contains("/nonexistent/cpu_dma_latency"), "{s}");
        assert!(s.contains("root"), "{s}");
    }

    #[test]
    fn the_request_is_written_as_a_native_s32() {
        // A plain file stands in for the device to check the bytes written.
        let dir = std::env::temp_dir().join(format!("kestrel-pmqos-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let f = dir.join("dev");
        std::fs::write(&f, [0xffu8; 4]).unwrap();
        let r = CpuLatencyRequest::hold_at(&f, 37).unwrap();
        assert_eq!(r.us(), 37);
        assert_eq!(effective_cpu_latency_us_at(&f).unwrap(), 37);
        drop(r);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
