//! A test's own folder of files ([`Scratch`]), included as a module by the tests that write
//! files (`#[path = ".../tests/support/scratch.rs"] mod scratch;`).

use std::path::{Path, PathBuf};

/// A folder of one test's files, `starcal-TAG-PID` in the system's temporary folder: made
/// empty, and removed with everything in it when dropped, also when the test fails (its panic
/// unwinds through the drop). Tests that run side by side in one process use different tags.
pub struct Scratch(PathBuf);

impl Scratch {
    /// The folder of tag `tag` (the test's name), emptied of what a killed run left there.
    pub fn new(tag: &str) -> Self {
        let dir = std::env::temp_dir().join(format!("starcal-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        Self(dir)
    }

    /// The folder.
    pub fn path(&self) -> &Path {
        &self.0
    }

    /// `name` in the folder, written with `content`.
    #[allow(
        dead_code,
        reason = "not every test that includes the module writes its files through it"
    )]
    pub fn file(&self, name: &str, content: &[u8]) -> PathBuf {
        let p = self.0.join(name);
        std::fs::write(&p, content).unwrap();
        p
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}
