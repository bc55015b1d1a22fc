//! The Gaussian model on the CPU, its initialisation and its file formats.

pub mod gaussians;
pub mod init;
pub mod ply;
pub mod sog;
pub mod splat;
pub mod spz;

use std::io;
use std::path::{Path, PathBuf};

pub use gaussians::GaussianCloud;

/// Whether `path` names a SOG folder's description (read as SOG whatever its extension).
fn is_sog_meta(path: &Path) -> bool {
    path.file_name().is_some_and(|n| n == sog::META)
}

/// The CRC-32 (IEEE, as ZIP and PNG use) of `bytes`: SOG archives and checkpoints carry one.
pub fn crc32(bytes: &[u8]) -> u32 {
    let mut crc = flate2::Crc::new();
    crc.update(bytes);
    crc.sum()
}

/// `point_cloud.ply` inside a run folder, the `meta.json` of a SOG folder, or the file itself.
pub fn model_path(model: &Path) -> PathBuf {
    if is_sog_folder(model) {
        model.join(sog::META)
    } else if model.is_dir() {
        model.join("point_cloud.ply")
    } else {
        model.to_path_buf()
    }
}

/// The folder of a model's run files (codebook.json, source.json): the run folder itself, or
/// the folder a model file is in.
pub fn run_folder_of(model: &Path) -> PathBuf {
    if model.is_dir() {
        model.to_path_buf()
    } else {
        model.parent().map(Path::to_path_buf).unwrap_or_default()
    }
}

/// A folder holding an unbundled SOG: a `meta.json` beside WebP images, and no run's
/// `point_cloud.ply`.
pub fn is_sog_folder(dir: &Path) -> bool {
    dir.join(sog::META).is_file()
        && !dir.join("point_cloud.ply").exists()
        && std::fs::read_dir(dir).is_ok_and(|entries| entries.flatten().any(|e| e.path().extension().is_some_and(|x| x.eq_ignore_ascii_case("webp"))))
}

/// A model file that could not be read or written; both name the file.
#[derive(Debug, thiserror::Error)]
pub enum FileError {
    /// (Not a `source`: the message already holds it, and anyhow would print it twice.)
    #[error("{path}: {error}")]
    Io { path: PathBuf, error: io::Error },
    #[error("{path}: {message}")]
    Invalid { path: PathBuf, message: String },
}

pub(crate) fn invalid(path: &Path, message: impl Into<String>) -> FileError {
    FileError::Invalid { path: path.to_path_buf(), message: message.into() }
}

/// The splat file formats, told apart by the file name's extension (anything else is PLY).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ModelFormat {
    /// The 3DGS PLY with this tool's features, instance ids and any extra properties.
    Ply,
    /// Niantic's compressed SPZ: quantised, SH up to degree 3, no extra properties.
    Spz,
    /// The web viewers' `.splat`: no view-dependent colour, no extra properties.
    Splat,
    /// PlayCanvas's SOG: a `.sog` bundle (a folder's `meta.json` reads too); quantised, no extra
    /// properties.
    Sog,
}

impl ModelFormat {
    /// The extensions a model file may have (the first is the default, PLY).
    pub const EXTENSIONS: [&str; 4] = ["ply", "spz", "splat", "sog"];

    /// Whether `ext` (any case) is one of [`Self::EXTENSIONS`].
    pub fn is_model_extension(ext: &str) -> bool {
        Self::EXTENSIONS.contains(&ext.to_ascii_lowercase().as_str())
    }

    pub fn of(path: &Path) -> ModelFormat {
        if is_sog_meta(path) {
            return ModelFormat::Sog;
        }
        match path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase).as_deref() {
            Some("spz") => ModelFormat::Spz,
            Some("splat") => ModelFormat::Splat,
            Some("sog") => ModelFormat::Sog,
            _ => ModelFormat::Ply,
        }
    }

    /// Whether features, instance ids and other extra properties survive a write.
    pub fn keeps_extensions(self) -> bool {
        self == ModelFormat::Ply
    }

    /// What a write in this format leaves out, as a note to append to a message ("" for PLY).
    pub fn losses_note(self) -> &'static str {
        match self {
            ModelFormat::Ply => "",
            ModelFormat::Spz => " (SPZ: quantised, without features or instance ids)",
            ModelFormat::Splat => " (.splat: base colour only (no view-dependent SH), without features or instance ids)",
            ModelFormat::Sog => " (SOG: quantised, without features or instance ids)",
        }
    }
}

/// Reads a PLY, SPZ, `.splat` or SOG file (by extension; a `meta.json` is a SOG folder's).
pub fn read_model_file(path: &Path) -> Result<GaussianCloud, FileError> {
    let format = ModelFormat::of(path);
    // As for writing: no extension is a PLY, another one is not a model (a mesh .obj that happens
    // to be a PLY inside is still refused, so the rule is the same both ways).
    if let Some(ext) = path.extension().and_then(|e| e.to_str()).filter(|e| !ModelFormat::is_model_extension(e) && !is_sog_meta(path)) {
        return Err(invalid(path, format!(".{ext} is not a model format this reads: a model file is .ply, .spz, .sog or .splat (or a SOG folder's meta.json)")));
    }
    if format == ModelFormat::Ply {
        return ply::read_ply(path);
    }
    let decoded = if is_sog_meta(path) {
        sog::decode_folder(path)
    } else {
        let bytes = std::fs::read(path).map_err(|source| FileError::Io { path: path.to_path_buf(), error: source })?;
        match format {
            ModelFormat::Spz => spz::decode(&bytes),
            ModelFormat::Sog => sog::decode(&bytes),
            _ => splat::decode(&bytes),
        }
    };
    // Quantised formats can still decode to an infinity (a SOG position range of 1e308): the
    // same refusal as the PLY reader's, naming this file rather than a later output.
    decoded.and_then(|cloud| cloud.check_finite().map(|()| cloud)).map_err(|m| invalid(path, m))
}

/// Says that a write clamps `count` Gaussians' log-scales into `range`, what `format` holds.
fn warn_clamped_scales(path: &Path, count: usize, (lo, hi): (f32, f32), format: &str) {
    if count > 0 {
        eprintln!("warning: {}: {count} Gaussians have a log-scale outside [{lo}, {hi:.2}], the range of {format}; it is clamped there", path.display());
    }
}

/// Writes `cloud` atomically in the format of `path`'s extension (see [`ModelFormat`]).
pub fn write_model_file(path: &Path, cloud: &GaussianCloud) -> Result<(), FileError> {
    if is_sog_meta(path) {
        return Err(invalid(path, "SOG is written as one bundled .sog file, not as a folder's meta.json"));
    }
    // A name without an extension is a PLY; another extension is a format this cannot write
    // (a .obj would otherwise get PLY bytes without a word).
    if let Some(ext) = path.extension().and_then(|e| e.to_str()).filter(|e| !ModelFormat::is_model_extension(e)) {
        return Err(invalid(path, format!(".{ext} is not a model format this writes: name it .ply, .spz, .sog or .splat")));
    }
    let bytes = match ModelFormat::of(path) {
        ModelFormat::Ply => return ply::write_ply(path, cloud),
        ModelFormat::Spz => {
            warn_clamped_scales(path, spz::clamped_scales(cloud), spz::LOG_SCALE_RANGE, "SPZ's 8-bit log-scales");
            spz::encode(cloud)
        }
        ModelFormat::Splat => {
            warn_clamped_scales(path, splat::clamped_scales(cloud), splat::LOG_SCALE_RANGE, "a .splat's 32-bit linear scales");
            splat::encode(cloud)
        }
        ModelFormat::Sog => sog::encode(cloud),
    };
    let bytes = bytes.map_err(|m| invalid(path, m))?;
    ply::write_atomic(path, &bytes).map_err(|source| FileError::Io { path: path.to_path_buf(), error: source })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn formats_follow_the_extension_and_files_round_trip() {
        assert_eq!(ModelFormat::of(Path::new("a/b.SPZ")), ModelFormat::Spz);
        assert_eq!(ModelFormat::of(Path::new("b.splat")), ModelFormat::Splat);
        assert_eq!(ModelFormat::of(Path::new("b.ply")), ModelFormat::Ply);
        assert_eq!(ModelFormat::of(Path::new("run")), ModelFormat::Ply);
        assert_eq!(ModelFormat::of(Path::new("x.sog")), ModelFormat::Sog);
        assert_eq!(ModelFormat::of(Path::new("scene/meta.json")), ModelFormat::Sog);
        let dir = crate::scene::test_util::temp_dir("formats");
        let cloud = spz::tests::varied(20);
        for name in ["m.ply", "m.spz", "m.splat", "m.sog"] {
            let path = dir.join(name);
            write_model_file(&path, &cloud).unwrap();
            let back = read_model_file(&path).unwrap();
            assert_eq!(back.len(), 20, "{name}");
            // SOG stores the Gaussians in Morton order.
            assert!(back.means.iter().any(|m| (0..3).all(|a| (m[a] - cloud.means[7][a]).abs() < 1e-3)), "{name}");
        }
        let err = write_model_file(&dir.join("m.obj"), &cloud).unwrap_err().to_string();
        assert!(err.contains("m.obj") && err.contains(".ply, .spz"), "{err}");
        assert!(!dir.join("m.obj").exists());
        std::fs::write(dir.join("bad.spz"), b"garbage").unwrap();
        let err = read_model_file(&dir.join("bad.spz")).unwrap_err().to_string();
        assert!(err.contains("bad.spz") && err.contains("gzip"), "{err}");
        // Reading follows the same extension rule as writing.
        std::fs::copy(dir.join("m.ply"), dir.join("m.txt")).unwrap();
        let err = read_model_file(&dir.join("m.txt")).unwrap_err().to_string();
        assert!(err.contains("m.txt") && err.contains("not a model format"), "{err}");
        // Whatever follows an SPZ's gzip stream is refused, not dropped.
        let mut twice = std::fs::read(dir.join("m.spz")).unwrap();
        twice.extend_from_within(..);
        std::fs::write(dir.join("twice.spz"), &twice).unwrap();
        let err = read_model_file(&dir.join("twice.spz")).unwrap_err().to_string();
        assert!(err.contains("twice.spz") && err.contains("follow the gzip stream"), "{err}");
        // An empty .splat is not an empty model.
        std::fs::write(dir.join("empty.splat"), b"").unwrap();
        let err = read_model_file(&dir.join("empty.splat")).unwrap_err().to_string();
        assert!(err.contains("empty.splat") && err.contains("empty"), "{err}");
        // A .splat's scales stay finite and positive for any log-scale, so it reads back.
        let mut extreme = cloud.clone();
        extreme.log_scales[0] = [100.0, -120.0, -3.0];
        write_model_file(&dir.join("extreme.splat"), &extreme).unwrap();
        let back = read_model_file(&dir.join("extreme.splat")).unwrap();
        assert_eq!(&back.log_scales[0][..2], &[splat::LOG_SCALE_RANGE.1, splat::LOG_SCALE_RANGE.0]);
    }
}
