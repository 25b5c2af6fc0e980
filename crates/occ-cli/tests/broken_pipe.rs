//! A closed stdout (`forecastocc ... | head`) ends the program quietly with status 0.

use std::process::{Command, Stdio};

#[test]
fn a_closed_stdout_exits_quietly() {
    for args in [&["model-summary", "--preset", "tiny"][..], &["--help"][..]] {
        // a pipe whose reading end is closed before the program starts: its first write fails
        // with EPIPE
        let (reader, writer) = std::io::pipe().expect("pipe");
        drop(reader);
        let out = Command::new(env!("CARGO_BIN_EXE_forecastocc"))
            .args(args)
            .stdout(writer)
            .stderr(Stdio::piped())
            .output()
            .expect("runs");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!stderr.contains("panicked"), "{args:?}: {stderr}");
        assert_eq!(out.status.code(), Some(0), "{args:?}: {stderr}");
    }
}
