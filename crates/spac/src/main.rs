//! The `spac` binary: [`spac::entry::main`] with spac's allocator.

// glibc malloc's mmap churn on large tensors costs ~1.8x in candle; mimalloc avoids it.
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() -> std::process::ExitCode {
    spac::entry::main()
}
