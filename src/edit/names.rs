//! Object names the user typed, kept beside the model they belong to: `X.names.json` next to
//! `X.ply` (`point_cloud.names.json` in a run folder). Names key on (level, instance id), the
//! codebook ids written into the PLY, so they stay valid for every copy of that model.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use crate::scene::MaskLevel;

pub type ObjectNames = HashMap<(MaskLevel, u32), String>;

#[derive(serde::Serialize, serde::Deserialize)]
struct NameEntry {
    level: MaskLevel,
    id: u32,
    name: String,
}

#[derive(serde::Serialize, serde::Deserialize)]
struct NamesFile {
    names: Vec<NameEntry>,
}

/// The names file of a model: a PLY file, or a run folder (its `point_cloud.ply`).
pub fn names_path(model: &Path) -> PathBuf {
    crate::model::model_path(model).with_extension("names.json")
}

/// The names saved with `model`; none when it has no names file.
pub fn read_names(model: &Path) -> Result<ObjectNames, String> {
    let path = names_path(model);
    let text = match std::fs::read_to_string(&path) {
        Ok(text) => text,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(ObjectNames::new()),
        Err(e) => return Err(format!("{}: {e}", path.display())),
    };
    let file: NamesFile = serde_json::from_str(&text).map_err(|e| format!("{}: not an object names file: {e}", path.display()))?;
    Ok(file.names.into_iter().map(|e| ((e.level, e.id), e.name)).collect())
}

/// Writes the names beside `model` (atomically); with no names, removes an old names file so
/// that it cannot name the objects of a different model. An SPZ, `.splat` or SOG model holds no ids
/// to name: nothing is written, and the names file of a PLY beside it (`X.ply` and `X.spz`
/// share `X.names.json`) stays.
/// The names of the objects `cloud` still has (an export without an object does not name it).
pub fn of_present_objects(names: &ObjectNames, cloud: &crate::model::GaussianCloud) -> ObjectNames {
    let mut present: HashMap<MaskLevel, std::collections::HashSet<u32>> = HashMap::new();
    names
        .iter()
        .filter(|((level, id), _)| {
            present.entry(*level).or_insert_with(|| crate::edit::instance_ids(cloud, *level).unwrap_or_default().into_iter().collect()).contains(id)
        })
        .map(|(k, v)| (*k, v.clone()))
        .collect()
}

pub fn write_names(model: &Path, names: &ObjectNames) -> Result<(), String> {
    if !crate::model::ModelFormat::of(&crate::model::model_path(model)).keeps_extensions() {
        return Ok(());
    }
    let path = names_path(model);
    if names.is_empty() {
        // A name too long to exist has no stale file to remove.
        return match std::fs::remove_file(&path) {
            Err(e) if !matches!(e.kind(), std::io::ErrorKind::NotFound | std::io::ErrorKind::InvalidFilename) => Err(format!("{}: {e}", path.display())),
            _ => Ok(()),
        };
    }
    let mut entries: Vec<NameEntry> = names.iter().map(|(&(level, id), name)| NameEntry { level, id, name: name.clone() }).collect();
    entries.sort_by_key(|e| (e.level as u8, e.id));
    let json = serde_json::to_string_pretty(&NamesFile { names: entries }).map_err(|e| e.to_string())?;
    crate::model::ply::write_atomic(&path, json.as_bytes()).map_err(|e| format!("{}: {e}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_beside_the_model_and_bad_files_name_themselves() {
        let dir = std::env::temp_dir().join(format!("unilift-names-{}", std::process::id()));
        std::fs::create_dir_all(dir.join("run")).unwrap();
        let ply = dir.join("edited.ply");
        assert_eq!(names_path(&ply), dir.join("edited.names.json"));
        assert_eq!(names_path(&dir.join("run")), dir.join("run").join("point_cloud.names.json"));
        assert!(read_names(&ply).unwrap().is_empty(), "no file: no names");
        let names: ObjectNames = [((MaskLevel::Object, 3), "lamp".to_string()), ((MaskLevel::Fine, 7), "lamp shade".to_string())].into();
        write_names(&ply, &names).unwrap();
        assert_eq!(read_names(&ply).unwrap(), names);
        // An SPZ, .splat or SOG beside the PLY shares its names file but holds no ids: it writes
        // nothing and removes nothing.
        for other in ["edited.spz", "edited.splat", "edited.sog"] {
            write_names(&dir.join(other), &[((MaskLevel::Object, 1), "other".to_string())].into()).unwrap();
            write_names(&dir.join(other), &ObjectNames::new()).unwrap();
            assert_eq!(read_names(&ply).unwrap(), names, "{other} touched the PLY's names");
        }
        write_names(&ply, &ObjectNames::new()).unwrap();
        assert!(!names_path(&ply).exists(), "an empty set removes the old file");
        std::fs::write(names_path(&ply), b"{ not json").unwrap();
        let err = read_names(&ply).unwrap_err();
        assert!(err.contains("edited.names.json"), "{err}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
