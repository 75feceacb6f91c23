//! Access probe for kestrel-bus's security tests (not for users): run as
//! another user, it tries to reach an instance's files and reports, one line
//! per path, `<op> <path> ok` or `<op> <path> err <errno>`.
//!
//! `kestrel-bus-access-probe <op> <path>...` with `<op>` one of:
//! - `read`: open read-only; `write`: open write-only (no truncation);
//! - `list`: read the directory; `connect`: connect a Unix datagram socket
//!   (then a stream socket if the type is wrong);
//! - `garbage`: open write-only and overwrite the first 16 bytes with `0xA5`;
//! - `truncate`: open write-only and truncate to 0 bytes;
//! - `create`: create the file exclusively, mode 0666, with 16 `0xA5` bytes.
//!
//! Uses std only (no iceoryx2), so it can be copied anywhere and run by any
//! user. Always exits 0 after handling every path.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::io::{Seek, SeekFrom, Write};
use std::os::unix::fs::OpenOptionsExt;
use std::os::unix::net::{UnixDatagram, UnixStream};

fn errno(e: &std::io::Error) -> i32 {
    e.raw_os_error().unwrap_or(-1)
}

fn run(op: &str, path: &str) -> Result<(), std::io::Error> {
    let mut o = std::fs::OpenOptions::new();
    match op {
        "read" => o.read(true).open(path).map(drop),
        "write" => o.write(true).open(path).map(drop),
        "list" => std::fs::read_dir(path).map(|d| {
            let _ = d.count();
        }),
        "connect" => match UnixDatagram::unbound().and_then(|s| s.connect(path)) {
            Ok(()) => Ok(()),
            Err(e) if errno(&e) == libc::EPROTOTYPE => UnixStream::connect(path).map(drop),
            Err(e) => Err(e),
        },
        "garbage" => {
            let mut f = o.write(true).open(path)?;
            f.seek(SeekFrom::Start(0))?;
            f.write_all(&[0xA5; 16])?;
            f.sync_all()
        }
        "truncate" => o.write(true).open(path)?.set_len(0),
        "create" => {
            let mut f = o.write(true).create_new(true).mode(0o666).open(path)?;
            f.write_all(&[0xA5; 16])
        }
        _ => Err(std::io::Error::other(format!("unknown op {op}"))),
    }
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let Some((op, paths)) = args.split_first() else {
        eprintln!("usage: kestrel-bus-access-probe <op> <path>...");
        std::process::exit(2);
    };
    let mut out = std::io::stdout().lock();
    for p in paths {
        match run(op, p) {
            Ok(()) => writeln!(out, "{op} {p} ok").unwrap(),
            Err(e) => writeln!(out, "{op} {p} err {}", errno(&e)).unwrap(),
        }
    }
}
