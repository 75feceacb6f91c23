//! `kestrel-attitude`: the attitude flight process as its own binary. Same as
//! `kestrel process attitude ...` (the multi-call form the launcher uses); see
//! [`kestrel::process`].

fn main() -> std::process::ExitCode {
    kestrel::process::main_for(kestrel::process::Role::Attitude)
}
