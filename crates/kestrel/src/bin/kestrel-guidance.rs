//! `kestrel-guidance`: the guidance flight process as its own binary. Same as
//! `kestrel process guidance ...` (the multi-call form the launcher uses); see
//! [`kestrel::process`].

fn main() -> std::process::ExitCode {
    kestrel::process::main_for(kestrel::process::Role::Guidance)
}
