//! Files: reading the observations and the camera together ([`load`]), the bundled lens, and
//! writing outputs safely: never onto an input ([`check_output`]), into a folder of the user's
//! only when asked ([`claim_folder`]), atomically ([`write_bytes`]: a temporary file renamed
//! over the old one). Errors name the file.

use starcal_core::io::{self, CameraFile, Observations};
use starcal_core::{Error, Model};
use std::path::Path;

/// Attaches the observation file to an error of the numerical core.
pub fn in_file(obs: &Path, e: Error) -> Error {
    match e {
        Error::Input { .. } => e,
        other => Error::input(obs.display().to_string(), 0, "", other.to_string()),
    }
}

/// [`in_file`], with an error of one star ([`Error::Star`]) on the star's line of `o`.
pub fn in_obs(obs: &Path, o: &Observations, e: Error) -> Error {
    match e {
        Error::Star { frame, star, what } => {
            match o.frame_rows.get(frame).and_then(|r| r.get(star)) {
                Some(&i) => Error::input(
                    obs.display().to_string(),
                    o.rows[i].line,
                    "ra_deg",
                    format!("frame '{}': {what}", o.frame_labels[frame]),
                ),
                None => in_file(obs, e),
            }
        }
        other => in_file(obs, other),
    }
}

/// Creates a directory and its parents, with the path in the error.
pub fn create_dir(dir: &Path) -> Result<(), Error> {
    std::fs::create_dir_all(dir).map_err(|e| {
        Error::input(
            dir.display().to_string(),
            0,
            "",
            format!("cannot create directory: {e}"),
        )
    })
}

/// Writes a text file, with the path in the error.
pub fn write_file(path: &Path, text: &str) -> Result<(), Error> {
    write_bytes(path, text.as_bytes())
}

/// Seed 000's lens prescription, built into the binary: the commands' default lens works from
/// any working directory.
pub const BUNDLED_LENS: &str = include_str!("../../../data/lens/sxg_double_gauss_45.toml");

/// The lens of a `--lens` option: the file as given, or the bundled seed 000 lens.
pub fn load_lens_arg(path: Option<&Path>) -> Result<starcal_core::optics::Lens, Error> {
    match path {
        Some(p) => io::load_lens(p),
        None => io::parse_lens(BUNDLED_LENS, "(bundled) data/lens/sxg_double_gauss_45.toml"),
    }
}

/// Refuses to write `out` when it is one of the command's `inputs` (the same file by another
/// name included): no command writes onto a file it reads.
pub fn check_output(out: &Path, inputs: &[&Path]) -> Result<(), Error> {
    let canon = |p: &Path| std::fs::canonicalize(p).ok();
    if let Some(o) = canon(out) {
        for i in inputs {
            if canon(i).as_ref() == Some(&o) {
                return Err(Error::input(
                    out.display().to_string(),
                    0,
                    "",
                    format!(
                        "is an input of this command ({}); write to another file",
                        i.display()
                    ),
                ));
            }
        }
    }
    Ok(())
}

/// The marker file of a folder starcal writes its outputs into.
pub const OUTPUT_MARKER: &str = ".starcal-output";

/// Claims the output folder `dir` of option `flag` before a command writes into it: refused
/// when it holds one of the command's `inputs` (no command writes beside, and so perhaps onto,
/// a file it reads), and when it exists with files in it but is not a folder starcal wrote
/// before (no [`OUTPUT_MARKER`] in it) unless `force`; a rerun into its own output folder
/// replaces its files. The folder is created and marked.
pub fn claim_folder(dir: &Path, flag: &str, inputs: &[&Path], force: bool) -> Result<(), Error> {
    let err = |message: String| Error::input(dir.display().to_string(), 0, flag, message);
    if let Ok(d) = std::fs::canonicalize(dir) {
        for i in inputs {
            let parent = std::fs::canonicalize(i)
                .ok()
                .and_then(|c| c.parent().map(Path::to_path_buf));
            if parent.as_deref() == Some(d.as_path()) {
                return Err(err(format!(
                    "holds an input of this command ({}); write into another folder",
                    i.display()
                )));
            }
        }
        let mut entries = std::fs::read_dir(&d).map_err(|e| err(format!("cannot read: {e}")))?;
        if !force && !d.join(OUTPUT_MARKER).exists() && entries.next().is_some() {
            return Err(err(String::from(
                "is not empty and was not written by starcal: give --force to write into it (files of the same names are replaced), or name a new folder",
            )));
        }
    }
    create_dir(dir)?;
    write_file(
        &dir.join(OUTPUT_MARKER),
        "written by starcal: a rerun may replace the files it wrote here\n",
    )
}

/// The error of a failed write to `path`.
pub fn write_error(path: &Path, e: &std::io::Error) -> Error {
    Error::input(
        path.display().to_string(),
        0,
        "",
        format!("cannot write: {e}"),
    )
}

/// The temporary file beside `path` that a write goes to before it is renamed onto `path`
/// (`.NAME.PID.tmp`), after creating `path`'s directory.
pub fn temp_beside(path: &Path) -> Result<std::path::PathBuf, Error> {
    if let Some(dir) = path.parent() {
        if !dir.as_os_str().is_empty() {
            create_dir(dir)?;
        }
    }
    let name = path.file_name().map_or_else(
        || std::ffi::OsString::from("out"),
        std::ffi::OsStr::to_os_string,
    );
    let mut tmp_name = std::ffi::OsString::from(".");
    tmp_name.push(&name);
    tmp_name.push(format!(".{}.tmp", std::process::id()));
    Ok(path.with_file_name(tmp_name))
}

/// Writes `bytes` to `path`, creating its directory; an error names the file. The bytes go to a
/// temporary file beside it ([`temp_beside`]), renamed over `path` once complete, so an
/// interrupted run leaves the old file whole.
pub fn write_bytes(path: &Path, bytes: &[u8]) -> Result<(), Error> {
    use std::io::Write as _;
    let tmp = temp_beside(path)?;
    let written = std::fs::File::create(&tmp)
        .and_then(|mut f| f.write_all(bytes).and_then(|()| f.sync_all()))
        .and_then(|()| std::fs::rename(&tmp, path));
    if let Err(e) = written {
        let _ = std::fs::remove_file(&tmp);
        return Err(write_error(path, &e));
    }
    Ok(())
}

/// Warns on standard error of the keys of a camera file that starcal does not know.
pub fn warn_unknown(path: &Path, cf: &CameraFile) {
    for k in &cf.unknown_keys {
        eprintln!("warning: {}: unknown key '{k}' ignored", path.display());
    }
}

/// Loads observations and a camera, applies `--model`, and checks them against each other.
pub fn load(
    obs: &Path,
    camera: &Path,
    model: Option<Model>,
) -> Result<(Observations, CameraFile), Error> {
    let mut cf = io::read_camera(camera)?;
    warn_unknown(camera, &cf);
    if let Some(m) = model {
        cf.camera.model = m;
    }
    let o = io::read_obs(obs)?;
    o.check_against(&cf.camera, &obs.display().to_string())?;
    // the effects the camera carries: every command sees the camera pixels and apparent
    // directions
    let o = match &cf.effects {
        Some(e) if !e.is_empty() => o.corrected(e, &obs.display().to_string())?,
        _ => o,
    };
    o.check_scale(&cf.camera, &obs.display().to_string())?;
    for (label, rows) in o.frame_labels.iter().zip(&o.frame_rows) {
        if rows.len() < 2 {
            return Err(Error::input(
                obs.display().to_string(),
                o.rows[rows[0]].line,
                "frame",
                format!(
                    "frame '{label}' has {} star; at least 2 are needed",
                    rows.len()
                ),
            ));
        }
    }
    Ok((o, cf))
}

/// Writes `text` to standard output. A closed pipe (`starcal ... | head`) ends the program
/// quietly with exit code 0, as `ls | head` does; any other failure (a full disk) is an error
/// naming standard output, never a panic.
pub fn emit(text: &str) -> Result<(), Error> {
    use std::io::Write as _;
    let mut out = std::io::stdout().lock();
    match out.write_all(text.as_bytes()).and_then(|()| out.flush()) {
        Ok(()) => Ok(()),
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => std::process::exit(0),
        Err(e) => Err(Error::input(
            "(standard output)",
            0,
            "",
            format!("cannot write: {e}"),
        )),
    }
}
