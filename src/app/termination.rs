//! Ending the viewer on a termination signal (SIGTERM, SIGHUP, Ctrl-C in its terminal) without
//! losing work: the unsaved training run or edited model goes into a new folder under the
//! recovery root, then the window closes. A second signal ends the process at once.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// How long the app waits for the save before it closes anyway (the signal's sender may follow
/// with SIGKILL; a save that takes longer than this is stuck).
pub const SAVE_DEADLINE: Duration = Duration::from_secs(300);

/// The exit status after a signal, as `unilift train` uses (128 + SIGINT).
pub const EXIT_STATUS: i32 = 130;

/// `$XDG_DATA_HOME/unilift/recovered`, `~/.local/share/unilift/recovered`, or
/// `./unilift-recovered` without a home.
pub fn recovery_root() -> PathBuf {
    crate::cli::user_dir("XDG_DATA_HOME", ".local/share").map_or_else(|| PathBuf::from("unilift-recovered"), |d| d.join("recovered"))
}

/// A folder under `root` that does not exist yet, named after what was open and when.
pub fn recovery_folder(root: &Path, opened: &Path, unix_seconds: u64) -> PathBuf {
    let name = opened.file_stem().map(|s| s.to_string_lossy().into_owned()).filter(|s| !s.is_empty()).unwrap_or_else(|| "session".into());
    let base = format!("{name}-{unix_seconds}");
    let mut dir = root.join(&base);
    let mut n = 2;
    while dir.exists() {
        dir = root.join(format!("{base}-{n}"));
        n += 1;
    }
    dir
}

/// Installs the process's signal handler: it sets the returned flag and wakes the UI; a second
/// signal exits at once. None (with a warning) when a handler is already installed.
pub fn install(wake: impl Fn() + Send + 'static) -> Option<Arc<AtomicBool>> {
    let flag = Arc::new(AtomicBool::new(false));
    let seen = flag.clone();
    let installed = ctrlc::set_handler(move || {
        if seen.swap(true, Ordering::SeqCst) {
            eprintln!("unilift: second termination signal: quitting without waiting for the save");
            std::process::exit(EXIT_STATUS);
        }
        wake();
    });
    match installed {
        Ok(()) => Some(flag),
        Err(e) => {
            eprintln!("warning: no termination-signal handler ({e}): a SIGTERM ends the viewer without saving");
            None
        }
    }
}

/// Where the app is in ending on a signal.
#[derive(Debug)]
pub enum Phase {
    /// No signal yet.
    Watching,
    /// The run (or, with `export`, the edited model) is being written into this folder.
    Saving { dir: PathBuf, since: Instant, export: bool },
    /// The window was asked to close.
    Closing,
}

/// The flag a signal sets and what the app has done about it.
#[derive(Debug)]
pub struct Termination {
    pub flag: Arc<AtomicBool>,
    pub root: PathBuf,
    pub phase: Phase,
}

impl Termination {
    pub fn new(flag: Arc<AtomicBool>, root: PathBuf) -> Termination {
        Termination { flag, root, phase: Phase::Watching }
    }

    pub fn signalled(&self) -> bool {
        self.flag.load(Ordering::SeqCst)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn recovery_folders_are_new_and_named_after_the_source() {
        let root = std::env::temp_dir().join(format!("unilift-recovery-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        let first = recovery_folder(&root, Path::new("/data/kitchen"), 42);
        assert_eq!(first, root.join("kitchen-42"));
        std::fs::create_dir_all(&first).unwrap();
        assert_eq!(recovery_folder(&root, Path::new("/data/kitchen/"), 42), root.join("kitchen-42-2"), "an existing folder is not reused");
        assert_eq!(recovery_folder(&root, Path::new("/models/room.ply"), 7), root.join("room-7"));
        assert_eq!(recovery_folder(&root, Path::new("/"), 7), root.join("session-7"));
        std::fs::remove_dir_all(&root).unwrap();
    }
}
