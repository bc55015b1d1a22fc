//! The command-line front ends of the headless jobs (train, render, bench, export, paste). Each parses its own
//! arguments and calls into the domain modules; errors carry context for the user (anyhow).

pub mod bench;
pub mod bench_seg;
pub mod demo;
pub mod edit;
pub mod render;
pub mod train;

pub use crate::model::ply::{create_dir_all, write_atomic};

/// A GPU context with the adapter printed, or an error that says what to install.
pub fn gpu(adapter: Option<&str>) -> anyhow::Result<crate::gpu::GpuContext> {
    let ctx = crate::gpu::GpuContext::new(adapter)?;
    eprintln!("GPU: {}", ctx.describe());
    Ok(ctx)
}

/// `$<xdg_var>/unilift`, else `~/<under_home>/unilift` (the XDG base-directory rule); `None`
/// without either.
pub fn user_dir(xdg_var: &str, under_home: &str) -> Option<std::path::PathBuf> {
    let set = |v: &str| std::env::var_os(v).filter(|d| !d.is_empty()).map(std::path::PathBuf::from);
    set(xdg_var).or_else(|| set("HOME").map(|home| home.join(under_home))).map(|d| d.join("unilift"))
}

/// A longer image side in pixels, at least [`crate::scene::MIN_TRAINING_SIDE`] (clap value
/// parser of the `--max-side` flags).
pub fn parse_training_side(text: &str) -> Result<u32, String> {
    let min = crate::scene::MIN_TRAINING_SIDE;
    match text.parse::<u32>() {
        Ok(v) if v >= min => Ok(v),
        Ok(v) => Err(format!("{v} px is below the {min} px minimum")),
        Err(e) => Err(format!("{text} is not a number of pixels ({e})")),
    }
}

/// An image side from 16 to 8192 pixels (clap value parser): a frame's buffers are allocated
/// up front, so a huge one would exhaust memory rather than fail.
pub fn parse_image_size(text: &str) -> Result<u32, String> {
    match text.parse::<u32>() {
        Ok(n) if (16..=8192).contains(&n) => Ok(n),
        Ok(n) => Err(format!("{n} px is outside 16 to 8192")),
        Err(e) => Err(format!("{text}: {e}")),
    }
}

/// A count of extra per-Gaussian channels (`TrainConfig::extra_channels`).
pub fn parse_channels(text: &str) -> Result<usize, String> {
    let max = crate::train::config::MAX_EXTRA_CHANNELS;
    match text.parse::<usize>() {
        Ok(n) if n % 4 == 0 && n <= max => Ok(n),
        Ok(n) => Err(format!("{n} is not a multiple of 4 up to {max} (the rasterizer blends channels four at a time)")),
        Err(e) => Err(format!("{text}: {e}")),
    }
}

/// A duration in seconds: finite and above zero.
pub fn parse_seconds(text: &str) -> Result<f64, String> {
    match text.parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 => Ok(v),
        Ok(v) => Err(format!("{v} is not a number of seconds above zero")),
        Err(e) => Err(format!("{text} is not a number of seconds ({e})")),
    }
}

/// An HDBSCAN min-cluster size: a cluster has at least two members.
pub fn parse_cluster_size(text: &str) -> Result<usize, String> {
    match text.parse::<usize>() {
        Ok(v) if v >= 2 => Ok(v),
        Ok(v) => Err(format!("{v} is not a cluster size (HDBSCAN's min cluster size is at least 2)")),
        Err(e) => Err(format!("{text} is not a cluster size ({e})")),
    }
}

/// Whether two paths name the same file or folder (as given, when either does not exist).
pub fn same_path(a: &std::path::Path, b: &std::path::Path) -> bool {
    match (std::fs::canonicalize(a), std::fs::canonicalize(b)) {
        (Ok(a), Ok(b)) => a == b,
        _ => a == b,
    }
}

/// Whether `path` lies inside `folder` (or is it), following links, also when the end of `path`
/// does not exist yet (its deepest existing ancestor is resolved and the rest appended).
pub fn lies_within(path: &std::path::Path, folder: &std::path::Path) -> bool {
    let Ok(folder) = std::fs::canonicalize(folder) else { return false };
    let absolute = if path.is_absolute() { path.to_path_buf() } else { std::env::current_dir().map(|d| d.join(path)).unwrap_or_else(|_| path.to_path_buf()) };
    let mut existing = absolute.as_path();
    let mut rest = Vec::new();
    let resolved = loop {
        if let Ok(real) = std::fs::canonicalize(existing) {
            break real;
        }
        match (existing.parent(), existing.file_name()) {
            (Some(parent), Some(name)) => {
                rest.push(name.to_os_string());
                existing = parent;
            }
            _ => return false,
        }
    };
    let full = rest.iter().rev().fold(resolved, |p, name| p.join(name));
    full.starts_with(folder)
}

/// A GPU context made on first use and then shared, for a command that runs others in turn
/// (`demo`): one device, its kernels compiled once, the adapter printed once.
#[derive(Default)]
pub struct SharedGpu(Option<crate::gpu::GpuContext>);

impl SharedGpu {
    pub fn get(&mut self, adapter: Option<&str>) -> anyhow::Result<crate::gpu::GpuContext> {
        if let Some(ctx) = &self.0 {
            return Ok(ctx.clone());
        }
        let ctx = gpu(adapter)?;
        self.0 = Some(ctx.clone());
        Ok(ctx)
    }
}

/// How a scene folder is read: the flags `train`, `render` and friends share.
#[derive(clap::Args, Debug, Clone, Default)]
pub struct SceneArgs {
    /// Resize images so the longer side is at most this many pixels (at least 16).
    #[arg(long, value_parser = crate::cli::parse_training_side)]
    pub max_side: Option<u32>,
    /// Divide image resolution by this factor (1 or more).
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..))]
    pub downscale: Option<u32>,
    /// Image folder inside the scene (e.g. `images_4`).
    #[arg(long)]
    pub images: Option<String>,
    /// Without splits.json or transforms_test.json, every N-th view is held out for testing
    /// (0 = none: every view trains) [default: 8; a resumed run, or a render of a run: the run's].
    #[arg(long)]
    pub eval_every: Option<usize>,
}

impl SceneArgs {
    pub fn load_options(&self) -> crate::scene::LoadOptions {
        self.load_options_over(&crate::scene::LoadOptions::default()).0
    }

    /// The options these flags give over `base` (a resumed run's: how it was read), and a note
    /// for each flag that reads the scene differently from `base`.
    pub fn load_options_over(&self, base: &crate::scene::LoadOptions) -> (crate::scene::LoadOptions, Vec<String>) {
        let mut notes = Vec::new();
        let mut differs = |flag: &str, was: String, now: String| {
            if was != now {
                notes.push(format!("{flag} {now} (the run was read with {was})"));
            }
        };
        let show = |v: Option<u32>| v.map_or("none".to_string(), |v| v.to_string());
        if self.max_side.is_some() {
            differs("--max-side", show(base.max_side), show(self.max_side));
        }
        if self.downscale.is_some() {
            differs("--downscale", show(base.downscale), show(self.downscale));
        }
        if let Some(images) = &self.images {
            differs("--images", base.images_dir.clone().unwrap_or_else(|| "images".into()), images.clone());
        }
        if let Some(n) = self.eval_every {
            differs("--eval-every", base.eval_every.to_string(), n.to_string());
        }
        let options = crate::scene::LoadOptions {
            images_dir: self.images.clone().or_else(|| base.images_dir.clone()),
            max_side: self.max_side.or(base.max_side),
            downscale: self.downscale.or(base.downscale),
            eval_every: self.eval_every.unwrap_or(base.eval_every),
            ..base.clone()
        };
        (options, notes)
    }
}

#[cfg(test)]
mod tests {
    use super::{lies_within, parse_cluster_size, parse_seconds};

    #[test]
    fn seconds_are_finite_and_positive() {
        assert_eq!(parse_seconds("2.5"), Ok(2.5));
        for bad in ["0", "-1", "nan", "inf", "soon"] {
            assert!(parse_seconds(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn cluster_sizes_under_two_are_refused() {
        assert_eq!(parse_cluster_size("2"), Ok(2));
        assert!(parse_cluster_size("1").unwrap_err().contains("at least 2"));
        assert!(parse_cluster_size("0").unwrap_err().contains("at least 2"));
        assert!(parse_cluster_size("x").is_err());
    }

    #[test]
    fn lies_within_resolves_folders_that_do_not_exist_yet() {
        let root = std::env::temp_dir().join(format!("unilift-lies-within-{}", std::process::id()));
        let scene = root.join("scene");
        std::fs::create_dir_all(scene.join("images")).unwrap();
        std::fs::create_dir_all(root.join("elsewhere")).unwrap();
        assert!(lies_within(&scene.join("images/metrics.json"), &scene));
        assert!(lies_within(&scene.join("new/deeper/metrics.json"), &scene), "a subfolder that does not exist yet is still inside");
        assert!(lies_within(&root.join("elsewhere/../scene/new/m.json"), &scene), "`..` through existing folders is resolved");
        assert!(!lies_within(&root.join("elsewhere/new/m.json"), &scene));
        assert!(!lies_within(&root.join("scene-2/m.json"), &scene), "a sibling with a longer name is not inside");
        #[cfg(unix)]
        {
            std::os::unix::fs::symlink(&scene, root.join("link")).unwrap();
            assert!(lies_within(&root.join("link/new/m.json"), &scene), "a link into the scene is followed");
        }
        std::fs::remove_dir_all(&root).unwrap();
    }
}
