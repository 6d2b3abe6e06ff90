//! Standard output that tolerates a closed pipe.
//!
//! `println!` panics when the reader has gone (`wrenchflow eval … | head`). A report line
//! nobody reads is not an error: the command still writes its files and exits normally, so
//! the write is dropped instead. Other write errors are dropped too — stdout is the
//! human-facing summary here, every result that matters also goes to a file or the bus.

use std::io::Write;

#[doc(hidden)]
pub fn write_line(args: std::fmt::Arguments<'_>) {
    let mut out = std::io::stdout().lock();
    let _ = out.write_fmt(args).and_then(|()| out.write_all(b"\n"));
}

/// `println!` for the CLI's summaries: never panics on a closed stdout.
#[macro_export]
macro_rules! outln {
    () => { $crate::out::write_line(format_args!("")) };
    ($($arg:tt)*) => { $crate::out::write_line(format_args!($($arg)*)) };
}
