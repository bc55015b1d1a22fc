//! Recently opened scenes, runs and PLY files: a small JSON list in the cache directory.

use std::path::{Path, PathBuf};

const MAX_ENTRIES: usize = 10;

#[derive(Debug, Default)]
pub struct RecentFiles {
    /// `None`: not persisted (tests, screenshots must not touch the user's list).
    file: Option<PathBuf>,
    pub entries: Vec<PathBuf>,
}

impl RecentFiles {
    /// The list in `unilift::cli::demo::cache_dir()/recent.json`.
    pub fn load_default() -> RecentFiles {
        Self::load(crate::cli::demo::cache_dir().join("recent.json"))
    }

    /// A missing or unreadable file is an empty list: the list is a convenience, never an error.
    pub fn load(file: PathBuf) -> RecentFiles {
        let entries = std::fs::read_to_string(&file).ok().and_then(|t| serde_json::from_str::<Vec<PathBuf>>(&t).ok()).unwrap_or_default();
        RecentFiles { file: Some(file), entries }
    }

    pub fn in_memory() -> RecentFiles {
        RecentFiles::default()
    }

    /// Moves `path` to the front and saves; returns a message when saving failed.
    pub fn push(&mut self, path: &Path) -> Option<String> {
        let path = std::fs::canonicalize(path).unwrap_or_else(|_| path.to_path_buf());
        self.entries.retain(|p| p != &path);
        self.entries.insert(0, path);
        self.entries.truncate(MAX_ENTRIES);
        self.save()
    }

    fn save(&self) -> Option<String> {
        let file = self.file.as_ref()?;
        let write = || -> std::io::Result<()> {
            if let Some(dir) = file.parent() {
                std::fs::create_dir_all(dir)?;
            }
            let json = serde_json::to_string_pretty(&self.entries).map_err(std::io::Error::other)?;
            crate::cli::write_atomic(file, json.as_bytes())
        };
        write().err().map(|e| format!("could not save the recent-files list {}: {e}", file.display()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn most_recent_first_without_duplicates_and_survives_garbage() {
        let dir = std::env::temp_dir().join(format!("unilift-recent-{}", std::process::id()));
        let file = dir.join("recent.json");
        let mut r = RecentFiles::load(file.clone());
        assert!(r.entries.is_empty());
        for p in ["/a", "/b", "/a"] {
            assert_eq!(r.push(Path::new(p)), None);
        }
        assert_eq!(RecentFiles::load(file.clone()).entries, vec![PathBuf::from("/a"), PathBuf::from("/b")]);
        std::fs::write(&file, "not json").unwrap();
        assert!(RecentFiles::load(file).entries.is_empty());
        let _ = std::fs::remove_dir_all(&dir);
    }
}
