//! Peer process of the `kestrel-bench` transport baselines: runs
//! [`kestrel_bench::peer_main`] with its command-line options (see there).
//! The `kestrel` binary exposes the same entry as a hidden subcommand.

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if let Err(e) = kestrel_bench::peer_main(&args) {
        eprintln!("kestrel-bench-peer: {e}");
        std::process::exit(1);
    }
}
