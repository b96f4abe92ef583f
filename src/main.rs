//! The `primo` command: a thin shell over the library; see `primo --help`.

mod cli;

// The command line names the library's modules as `crate::session`, `crate::recordings`, ... as it
// did when it was a module of the library; importing the library's root here keeps those paths
// valid, for every module the library has now or adds later.
use primo::*;

fn main() {
    // Output piped into `head` and the like: end quietly when the reader goes away, as command-line
    // tools do, instead of panicking on the failed write.
    #[cfg(unix)]
    // SAFETY: restoring the default disposition of SIGPIPE before any thread starts.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    std::process::exit(cli::main());
}
