//! Train/test split: `splits.json`, else the format's own split (transforms_test.json), else every
//! `eval_every`-th view by name.

use std::collections::HashSet;
use std::path::Path;

use serde::{Deserialize, Serialize};

use super::{list_some, SceneError, View};
use crate::model::ply::write_atomic;

pub const SPLITS_FILE: &str = "splits.json";

#[derive(Serialize, Deserialize)]
struct Splits {
    train: Vec<String>,
    test: Vec<String>,
}

/// Splits `views` (sorted by name) into train and test.
pub(crate) fn assign(
    root: &Path,
    views: Vec<View>,
    format_test: Option<&[String]>,
    eval_every: usize,
    warnings: &mut Vec<String>,
) -> Result<(Vec<View>, Vec<View>), SceneError> {
    let path = root.join(SPLITS_FILE);
    let (train, test): (Vec<View>, Vec<View>) = if path.is_file() {
        let text = std::fs::read_to_string(&path).map_err(|e| SceneError::io(&path, e))?;
        let splits: Splits = serde_json::from_str(&text).map_err(|e| SceneError::invalid(&path, format!("bad splits file: {e}")))?;
        let known: HashSet<&str> = views.iter().map(|v| v.stem.as_str()).collect();
        let unknown: Vec<String> = splits.train.iter().chain(&splits.test).filter(|s| !known.contains(s.as_str())).cloned().collect();
        if !unknown.is_empty() {
            // The likely cause: a frame the camera file lists was skipped for a missing image.
            let skipped = warnings.iter().find(|w| w.contains("whose image is missing")).map(|w| format!(" ({w})")).unwrap_or_default();
            return Err(SceneError::invalid(&path, format!("names views the scene does not have: {}{skipped}", list_some(&unknown))));
        }
        let train_set: HashSet<&str> = splits.train.iter().map(String::as_str).collect();
        let test_set: HashSet<&str> = splits.test.iter().map(String::as_str).collect();
        let both: Vec<String> = train_set.intersection(&test_set).map(|s| s.to_string()).collect();
        if !both.is_empty() {
            return Err(SceneError::invalid(&path, format!("views listed in both train and test: {}", list_some(&both))));
        }
        let unused: Vec<String> =
            views.iter().filter(|v| !train_set.contains(v.stem.as_str()) && !test_set.contains(v.stem.as_str())).map(|v| v.stem.clone()).collect();
        if !unused.is_empty() {
            warnings.push(format!("{SPLITS_FILE}: {} views are in neither split and are not used: {}", unused.len(), list_some(&unused)));
        }
        let (test, rest): (Vec<View>, Vec<View>) = views.into_iter().partition(|v| test_set.contains(v.stem.as_str()));
        let train = rest.into_iter().filter(|v| train_set.contains(v.stem.as_str())).collect();
        (train, test)
    } else if let Some(test_stems) = format_test {
        let set: HashSet<&str> = test_stems.iter().map(String::as_str).collect();
        let (test, train) = views.into_iter().partition(|v| set.contains(v.stem.as_str()));
        (train, test)
    } else {
        let mut train = Vec::new();
        let mut test = Vec::new();
        for (i, v) in views.into_iter().enumerate() {
            if eval_every > 0 && i % eval_every == 0 {
                test.push(v);
            } else {
                train.push(v);
            }
        }
        (train, test)
    };
    if train.is_empty() {
        let why = if root.join(SPLITS_FILE).exists() || format_test.is_some() {
            String::new()
        } else {
            // Without a split file every N-th view is held out, view 0 among them.
            format!(" ({} view{}, every {eval_every}th held out for testing; --eval-every 0 trains on every view)", test.len(), if test.len() == 1 { "" } else { "s" })
        };
        return Err(SceneError::invalid(root, format!("the split leaves no training views{why}")));
    }
    Ok((train, test))
}

/// Writes `{"train": [...], "test": [...]}` (view stems) atomically.
pub fn write_splits(path: &Path, train: &[String], test: &[String]) -> std::io::Result<()> {
    let splits = Splits { train: train.to_vec(), test: test.to_vec() };
    let json = serde_json::to_vec_pretty(&splits).map_err(std::io::Error::other)?;
    write_atomic(path, &json)
}

#[cfg(test)]
mod tests {
    use super::super::test_util::*;
    use super::super::{colmap, load_scene, Camera, LoadOptions};
    use super::*;
    use glam::{Mat3, Vec3};

    fn scene(name: &str, n: usize) -> TempDir {
        let root = temp_dir(name);
        let views: Vec<(String, Camera)> = (0..n)
            .map(|i| {
                let c = Camera { width: 8, height: 6, fx: 8.0, fy: 8.0, cx: 4.0, cy: 3.0, rotation: Mat3::IDENTITY, translation: Vec3::new(i as f32, 0.0, 2.0) };
                (format!("img{i:02}.png"), c)
            })
            .collect();
        colmap::write_text(&root.join("sparse/0"), &views, None).unwrap();
        for (n, _) in &views {
            write_png(&root.join("images").join(n), 8, 6);
        }
        root
    }

    fn stems(v: &[View]) -> Vec<&str> {
        v.iter().map(|v| v.stem.as_str()).collect()
    }

    #[test]
    fn splits_file_decides() {
        let root = scene("splits", 5);
        write_splits(&root.join(SPLITS_FILE), &["img00".into(), "img02".into(), "img03".into()], &["img04".into()]).unwrap();
        let s = load_scene(&root, &LoadOptions::default()).unwrap();
        assert_eq!(stems(&s.train), ["img00", "img02", "img03"]);
        assert_eq!(stems(&s.test), ["img04"]);
        assert!(s.warnings.iter().any(|w| w.contains("img01")), "{:?}", s.warnings);

        write_splits(&root.join(SPLITS_FILE), &["img00".into(), "nope".into()], &[]).unwrap();
        let err = load_scene(&root, &LoadOptions::default()).unwrap_err().to_string();
        assert!(err.contains("splits.json") && err.contains("nope"), "{err}");

        std::fs::write(root.join(SPLITS_FILE), b"{\"train\": 3}").unwrap();
        let err = load_scene(&root, &LoadOptions::default()).unwrap_err().to_string();
        assert!(err.contains("splits.json"), "{err}");
    }

    #[test]
    fn eval_every_without_splits_file() {
        let root = scene("every", 5);
        let s = load_scene(&root, &LoadOptions { eval_every: 2, ..LoadOptions::default() }).unwrap();
        assert_eq!(stems(&s.test), ["img00", "img02", "img04"]);
        assert_eq!(stems(&s.train), ["img01", "img03"]);
        let s = load_scene(&root, &LoadOptions { eval_every: 0, ..LoadOptions::default() }).unwrap();
        assert!(s.test.is_empty());
        assert!(load_scene(&root, &LoadOptions { eval_every: 1, ..LoadOptions::default() }).is_err());
    }
}
