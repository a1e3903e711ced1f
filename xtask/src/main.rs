//! `cargo xtask <command>`: the project's commands (see `lib.rs`).

/// The tape allocates one matrix per recorded node; mimalloc keeps those pages instead of
/// returning and re-faulting them on every update as glibc's malloc does.
#[global_allocator]
static ALLOC: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() -> std::process::ExitCode {
    std::process::ExitCode::from(xtask::main_with(std::env::args_os()))
}
