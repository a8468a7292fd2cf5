//! Runs the real `starcal-repro` binary: its reproductions end cleanly, refuse counts past
//! their limits with one error line (never an abort), claim their output folders, and need no
//! repository as working directory.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    reason = "a test fails by panicking"
)]

/// The binary under test (for the harness).
const BIN: &str = env!("CARGO_BIN_EXE_starcal-repro");

#[path = "../../../tests/support/harness.rs"]
mod harness;
#[path = "../../../tests/support/scratch.rs"]
mod scratch;
use harness::{bin, expect_error, root, run};
use scratch::Scratch;
use std::path::Path;

#[test]
fn fig2_writes_csv_and_png() {
    let scr = Scratch::new("repro-fig2_writes_csv_and_png");
    let dir = scr.path().join("fig2");
    let (code, _, err) = run(&[
        "fig2",
        "--out",
        dir.to_str().unwrap(),
        "--trials",
        "5",
        "--step",
        "0.5",
    ]);
    assert_eq!(code, 0, "{err}");
    let csv = std::fs::read_to_string(dir.join("fig2.csv")).unwrap();
    assert_eq!(csv.lines().count(), 4, "header + 3 noise levels");
    assert!(csv.starts_with("noise_px,trials,delta_r_eq19_clean_arcsec"));
    let png = std::fs::read(dir.join("fig2.png")).unwrap();
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    assert!(png.len() > 10_000);
    expect_error(
        &["fig2", "--out", dir.to_str().unwrap(), "--step", "0"],
        &["step"],
    );
}

/// Every count has a limit checked before anything is allocated.
#[test]
fn huge_counts_are_refused() {
    let scr = Scratch::new("repro-huge_counts_are_refused");
    let out = scr.path().join("huge");
    let out = out.to_str().unwrap();
    for (args, needle) in [
        (
            &["tables", "--trials", "1000000000000"][..],
            "at most 100000 trials",
        ),
        (
            &["start", "--trials", "1000000000000"],
            "at most 100000 trials",
        ),
        (
            &["fig2", "--out", out, "--trials", "100000000000"],
            "at most 100000 trials",
        ),
        (
            &["angle-model", "--fields", "1000000000000"],
            "at most 100000 fields",
        ),
        (
            &["thermal-diagnosis", "--frames", "1000000000000"],
            "at most 10000 frames",
        ),
        (
            &["blind", "run", out, "--threads", "1000000000"],
            "at most 1024 threads",
        ),
    ] {
        expect_error(args, &[needle]);
    }
    assert!(!Path::new(out).exists(), "nothing written");
}

/// A closed pipe ends quietly.
#[test]
fn a_closed_pipe_ends_quietly() {
    use std::process::Stdio;
    let mut child = bin()
        .args(["zy3"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    drop(child.stdout.take());
    let out = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(0), "{err}");
    assert!(err.is_empty(), "{err}");
}

/// The default lens and the ZY-3 frame are built into the binary.
#[test]
fn the_defaults_need_no_repository() {
    let scr = Scratch::new("repro-the_defaults_need_no_repository");
    let dir = scr.path().join("repro-elsewhere");
    std::fs::create_dir_all(&dir).unwrap();
    for args in [&["angle-model", "--json"][..], &["zy3", "--json"]] {
        let out = bin().current_dir(&dir).args(args).output().unwrap();
        assert_eq!(
            out.status.code(),
            Some(0),
            "{args:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
}

/// Output folders: a folder of the user's needs --force, one that holds an input is refused.
#[test]
fn output_folders_are_claimed() {
    let scr = Scratch::new("repro-output_folders_are_claimed");
    let base = scr.path().join("folders");
    let _ = std::fs::remove_dir_all(&base);
    let user = base.join("mine");
    std::fs::create_dir_all(&user).unwrap();
    std::fs::write(user.join("fig2.csv"), "mine\n").unwrap();
    let u = user.to_str().unwrap();
    expect_error(&["fig2", "--out", u, "--trials", "2"], &["--force"]);
    expect_error(&["blind", "generate", u], &["--force"]);
    assert_eq!(
        std::fs::read_to_string(user.join("fig2.csv")).unwrap(),
        "mine\n"
    );
    let lens = user.join("lens.toml");
    std::fs::copy(root().join("data/lens/sxg_double_gauss_45.toml"), &lens).unwrap();
    let l = lens.to_str().unwrap();
    for args in [
        &[
            "thermal-diagnosis",
            "--out",
            u,
            "--lens",
            l,
            "--force",
            "--frames",
            "4",
        ][..],
        &["geo", "--out", u, "--lens", l, "--force"],
    ] {
        expect_error(args, &["holds an input of this command"]);
    }
}
