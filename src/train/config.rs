//! The training configuration: one serde struct, defaults from the released 3DGS / Unified-Lift
//! code (METHOD.md §3). Written as `config.json` next to every run.

use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainConfig {
    /// Training iterations (released: 30,000).
    pub iterations: u32,
    /// Seed for initialisation and view order.
    pub seed: u64,
    /// Highest SH degree; one band is added every `sh_degree_interval` iterations.
    pub sh_degree: u32,
    pub sh_degree_interval: u32,
    /// Background colour blended behind the Gaussians.
    pub background: [f32; 3],
    /// Weight of the D-SSIM term: loss = (1 − λ)·L1 + λ·(1 − SSIM).
    pub ssim_weight: f32,
    /// Learning rate of positions at the start, times the scene extent.
    pub position_lr_init: f32,
    /// ... and at the end (exponential decay in between).
    pub position_lr_final: f32,
    pub sh_dc_lr: f32,
    pub sh_rest_lr: f32,
    pub opacity_lr: f32,
    pub scale_lr: f32,
    pub rotation_lr: f32,
    /// Learning rate of the extra per-Gaussian channels (instance features).
    pub feature_lr: f32,
    pub adam_beta1: f32,
    pub adam_beta2: f32,
    pub adam_eps: f32,
    /// Densification runs every `densify_interval` iterations in [densify_from, densify_until).
    pub densify_from: u32,
    pub densify_until: u32,
    pub densify_interval: u32,
    /// Mean view-space (NDC) positional gradient above which a Gaussian is cloned or split.
    pub densify_grad_threshold: f32,
    /// Gaussians larger than this fraction of the extent are split, smaller ones cloned.
    pub percent_dense: f32,
    /// Prune Gaussians whose opacity falls below this.
    pub prune_opacity: f32,
    /// After the first opacity reset, prune Gaussians wider than this on screen (pixels)...
    pub prune_screen_size: f32,
    /// ... or than this fraction of the extent in world space.
    pub prune_world_size: f32,
    /// Reset opacities to at most `opacity_reset_value` every this many iterations.
    pub opacity_reset_interval: u32,
    pub opacity_reset_value: f32,
    /// Never grow beyond this many Gaussians.
    pub max_gaussians: usize,
    /// Number of random initial points when the scene has none (SfM points are used otherwise).
    pub random_init_points: usize,
    /// Extra channels per Gaussian (0 for RGB-only training; instance features later).
    pub extra_channels: usize,
    /// Whether extra-channel gradients reach opacity and geometry (released code: no).
    pub feature_geometry: bool,
    /// Train instance features and codebooks when the scene has masks.
    pub segment: bool,
    /// Weight of the contrastive loss (a sum over pixels, mean over masks; released 1e-6).
    pub contrastive_weight: f32,
    /// Weight of the feature-norm regulariser mean (|F| − 1)² (released 1e-6).
    pub norm_weight: f32,
    /// Pixels sampled per view for the contrastive loss.
    pub contrastive_samples: usize,
    /// Codes per level (L); must exceed the number of objects.
    pub codebook_size: usize,
    pub codebook_lr: f32,
    /// Weight of the sparsity (cross-entropy / ln L) loss (released 1e-4; paper 1e-3).
    pub sparsity_weight: f32,
    /// Weight of the concentration loss (released 1.0; paper 0.1).
    pub concentration_weight: f32,
    pub use_concentration: bool,
    /// Concentration as an L1 norm (paper) instead of the plain L2 norm (released).
    pub l1_concentration: bool,
    /// Area-aware ID mapping (sum of probabilities per mask) instead of Panoptic Lifting's
    /// area-normalised cost.
    pub area_aware: bool,
    /// Gate the codebook losses with the noisy-label filter (Eq. 7).
    pub noisy_label_filter: bool,
    /// Keep pixels whose uncertainty W is at most this.
    pub noisy_label_tau: f32,
    /// Let the codebook losses' gradients reach the features (released code: no, they are
    /// detached and train only the codebook).
    pub codebook_grad_to_features: bool,
    /// Skip the sparsity term in a step where every kept pixel's argmax already equals its
    /// pseudo-label (released code: yes).
    pub skip_agreeing_sparsity: bool,
    /// Train the features with the contrastive loss (PL-GS does not: it trains them through the
    /// codebook alone).
    pub contrastive: bool,
    /// Train the codebooks (the contrastive-clustering baseline does not: its ids come from
    /// HDBSCAN on the per-Gaussian features after training).
    pub codebook: bool,
    /// Pixels per view (drawn uniformly) for the codebook's association, assignment and losses;
    /// 0 = every pixel (released code). Sampling keeps the area-aware sums proportional to mask
    /// areas; it trades noise for speed on slow devices.
    pub codebook_pixels: usize,
    /// Treat mask id 0 as "no mask": its pixels join neither the contrastive loss nor the
    /// codebook terms (released code: id 0 is an ordinary mask).
    pub ignore_mask_zero: bool,
    /// Mask levels to train; empty = every level the scene has.
    pub mask_levels: Vec<crate::scene::MaskLevel>,
    /// HDBSCAN min-cluster size (per-Gaussian features) for runs without a trained codebook.
    pub cluster_min_size: usize,
    /// Inference (ids of Gaussians and rendered pixels) leaves out codes whose usage, the
    /// running share of training pixels the assignment gave them (about the last 100 steps), is
    /// below this. Such codes only took stray masks; left in, they split objects into fragments.
    /// 0 = every code (released code). Stored in codebook.json; `render --min-usage` overrides.
    pub min_code_usage: f32,
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig {
            iterations: 30_000,
            seed: 0,
            sh_degree: 3,
            sh_degree_interval: 1000,
            background: [0.0, 0.0, 0.0],
            ssim_weight: 0.2,
            position_lr_init: 1.6e-4,
            position_lr_final: 1.6e-6,
            sh_dc_lr: 2.5e-3,
            sh_rest_lr: 2.5e-3 / 20.0,
            opacity_lr: 0.05,
            scale_lr: 5e-3,
            rotation_lr: 1e-3,
            feature_lr: 2.5e-3,
            adam_beta1: 0.9,
            adam_beta2: 0.999,
            adam_eps: 1e-15,
            densify_from: 500,
            densify_until: 10_000,
            densify_interval: 100,
            densify_grad_threshold: 2e-4,
            percent_dense: 0.01,
            prune_opacity: 0.005,
            prune_screen_size: 20.0,
            prune_world_size: 0.1,
            opacity_reset_interval: 3000,
            opacity_reset_value: 0.01,
            max_gaussians: 3_000_000,
            random_init_points: 10_000,
            extra_channels: 0,
            feature_geometry: false,
            segment: true,
            contrastive_weight: 1e-6,
            norm_weight: 1e-6,
            contrastive_samples: 32_768,
            codebook_size: 256,
            codebook_lr: 5e-4,
            sparsity_weight: 1e-4,
            concentration_weight: 1.0,
            use_concentration: true,
            l1_concentration: false,
            area_aware: true,
            noisy_label_filter: true,
            noisy_label_tau: 0.8,
            codebook_grad_to_features: false,
            skip_agreeing_sparsity: true,
            contrastive: true,
            codebook: true,
            cluster_min_size: 50,
            codebook_pixels: 0,
            mask_levels: Vec::new(),
            ignore_mask_zero: false,
            min_code_usage: 1e-3,
        }
    }
}

/// The most codes a codebook may have: ids are written as 16-bit PNGs (`render --mode ids`).
pub const MAX_CODEBOOK_SIZE: usize = 65_536;

/// The most extra channels a Gaussian carries (16 per mask level; `--channels` without masks).
pub const MAX_EXTRA_CHANNELS: usize = 256;

/// Segmentation methods and ablations (`--method`), as changes to the configuration.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Method {
    /// Unified-Lift as released: area-aware mapping, concentration, noisy-label filter.
    Unilift,
    /// The same with the paper's loss weights (sparsity 1e-3, concentration 0.1, L1 norm).
    UniliftPaper,
    /// Object-level codebook with Panoptic Lifting's area-normalised mapping, no concentration,
    /// no filter.
    CodebookBaseline,
    /// Codebook baseline + concentration.
    #[value(name = "+concentration")]
    #[serde(rename = "+concentration")]
    PlusConcentration,
    /// + concentration + area-aware mapping (no filter).
    #[value(name = "+area-aware")]
    #[serde(rename = "+area-aware")]
    PlusAreaAware,
    /// Panoptic-Lifting-GS: direct end-to-end lifting, the features trained only through the
    /// codebook's cross-entropy with area-normalised Hungarian matching (no contrastive loss,
    /// concentration or filter).
    PlGs,
    /// OmniSeg3D-GS-like: contrastive features only, ids from HDBSCAN on the per-Gaussian
    /// features after training (`cluster_min_size`).
    ContrastiveCluster,
}

impl Method {
    pub fn apply(self, c: &mut TrainConfig) {
        let d = TrainConfig::default();
        c.area_aware = d.area_aware;
        c.use_concentration = d.use_concentration;
        c.noisy_label_filter = d.noisy_label_filter;
        c.contrastive = d.contrastive;
        c.codebook = d.codebook;
        c.codebook_grad_to_features = d.codebook_grad_to_features;
        c.skip_agreeing_sparsity = d.skip_agreeing_sparsity;
        match self {
            Method::Unilift => {}
            Method::UniliftPaper => {
                c.sparsity_weight = 1e-3;
                c.concentration_weight = 0.1;
                c.l1_concentration = true;
            }
            Method::CodebookBaseline => {
                c.area_aware = false;
                c.use_concentration = false;
                c.noisy_label_filter = false;
            }
            Method::PlusConcentration => {
                c.area_aware = false;
                c.noisy_label_filter = false;
            }
            Method::PlusAreaAware => c.noisy_label_filter = false,
            Method::PlGs => {
                c.contrastive = false;
                c.codebook_grad_to_features = true;
                c.area_aware = false;
                c.use_concentration = false;
                c.noisy_label_filter = false;
                // Every step's cross-entropy trains the features: no skipping.
                c.skip_agreeing_sparsity = false;
            }
            Method::ContrastiveCluster => c.codebook = false,
        }
    }
}

impl TrainConfig {
    /// Position learning rate at `step` (log-linear from init to final over all iterations).
    pub fn position_lr(&self, step: u32, extent: f32) -> f32 {
        let t = (step as f32 / self.iterations.max(1) as f32).clamp(0.0, 1.0);
        let lr = (self.position_lr_init.ln() * (1.0 - t) + self.position_lr_final.ln() * t).exp();
        lr * extent
    }

    /// SH degree active at `step` (0-based).
    pub fn active_sh_degree(&self, step: u32) -> u32 {
        (step / self.sh_degree_interval.max(1)).min(self.sh_degree)
    }

    /// The levels to train, in the scene's order, from those the scene has.
    /// `base` reading only the mask levels this training uses ([`Self::masks_to_load`]).
    pub fn load_options(&self, base: &crate::scene::LoadOptions) -> crate::scene::LoadOptions {
        crate::scene::LoadOptions { mask_levels: self.masks_to_load(), ..base.clone() }
    }

    /// The mask levels training reads, for [`crate::scene::LoadOptions::mask_levels`]: none
    /// without segmentation, the requested ones, or (`None`) every level the scene has.
    fn masks_to_load(&self) -> Option<Vec<crate::scene::MaskLevel>> {
        if !self.segment {
            Some(Vec::new())
        } else if !self.mask_levels.is_empty() {
            Some(self.mask_levels.clone())
        } else {
            None
        }
    }

    pub fn levels_of(&self, available: &[crate::scene::MaskLevel]) -> Result<Vec<crate::scene::MaskLevel>, String> {
        if self.mask_levels.is_empty() {
            return Ok(available.to_vec());
        }
        if let Some(missing) = self.mask_levels.iter().find(|l| !available.contains(l)) {
            // `available` holds only the requested levels that loaded, not every folder there is.
            return Err(format!("the scene has no {} folder for the requested {missing:?} level (--levels)", missing.folder()));
        }
        Ok(available.iter().copied().filter(|l| self.mask_levels.contains(l)).collect())
    }

    pub fn validate(&self) -> Result<(), String> {
        if self.iterations == 0 {
            return Err("iterations must be at least 1".into());
        }
        if self.sh_degree > 3 {
            return Err(format!("sh_degree {} is above 3", self.sh_degree));
        }
        let non_negative = [
            ("position_lr_init", self.position_lr_init),
            ("position_lr_final", self.position_lr_final),
            ("sh_dc_lr", self.sh_dc_lr),
            ("sh_rest_lr", self.sh_rest_lr),
            ("opacity_lr", self.opacity_lr),
            ("scale_lr", self.scale_lr),
            ("rotation_lr", self.rotation_lr),
            ("feature_lr", self.feature_lr),
            ("codebook_lr", self.codebook_lr),
            ("densify_grad_threshold", self.densify_grad_threshold),
            ("percent_dense", self.percent_dense),
            ("prune_opacity", self.prune_opacity),
            ("prune_screen_size", self.prune_screen_size),
            ("prune_world_size", self.prune_world_size),
            ("contrastive_weight", self.contrastive_weight),
            ("norm_weight", self.norm_weight),
            ("sparsity_weight", self.sparsity_weight),
            ("concentration_weight", self.concentration_weight),
        ];
        if let Some((name, v)) = non_negative.iter().find(|(_, v)| !(v.is_finite() && *v >= 0.0)) {
            return Err(format!("{name} is {v}; it must be finite and not negative"));
        }
        // The position rate decays log-linearly: both ends must be positive.
        if !(self.position_lr_init > 0.0 && self.position_lr_final > 0.0) {
            return Err("position_lr_init and position_lr_final must be positive (the rate decays log-linearly between them)".into());
        }
        if !self.extra_channels.is_multiple_of(4) || self.extra_channels > MAX_EXTRA_CHANNELS {
            return Err(format!("extra_channels is {}; it must be a multiple of 4 up to {MAX_EXTRA_CHANNELS} (the rasterizer blends channels four at a time)", self.extra_channels));
        }
        if !(2..=MAX_CODEBOOK_SIZE).contains(&self.codebook_size) {
            return Err(format!("codebook_size is {}; it must be 2 to {MAX_CODEBOOK_SIZE} (ids are written as 16-bit images)", self.codebook_size));
        }
        // Adam divides by sqrt(v) + eps and by 1 - beta^t: outside these ranges a step is
        // non-finite even with finite gradients.
        if !(self.adam_eps > 0.0 && self.adam_eps.is_finite()) {
            return Err(format!("adam_eps is {}; it must be positive", self.adam_eps));
        }
        if let Some((name, v)) = [("adam_beta1", self.adam_beta1), ("adam_beta2", self.adam_beta2)].into_iter().find(|(_, v)| !(0.0..1.0).contains(v)) {
            return Err(format!("{name} is {v}; it must be at least 0 and below 1"));
        }
        let unit = [("ssim_weight", self.ssim_weight), ("opacity_reset_value", self.opacity_reset_value), ("noisy_label_tau", self.noisy_label_tau), ("min_code_usage", self.min_code_usage)];
        if let Some((name, v)) = unit.iter().find(|(_, v)| !(0.0..=1.0).contains(v)) {
            return Err(format!("{name} is {v}; it must be in [0, 1]"));
        }
        if self.background.iter().any(|v| !v.is_finite()) {
            return Err(format!("background {:?} is not finite", self.background));
        }
        if self.densify_interval == 0 || self.opacity_reset_interval == 0 {
            return Err("densify_interval and opacity_reset_interval must be positive".into());
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn negative_or_nan_learning_rates_are_refused() {
        assert!(TrainConfig::default().validate().is_ok());
        let err = TrainConfig { opacity_lr: -0.05, ..Default::default() }.validate().unwrap_err();
        assert!(err.contains("opacity_lr is -0.05"), "{err}");
        assert!(TrainConfig { feature_lr: f32::NAN, ..Default::default() }.validate().unwrap_err().contains("feature_lr"));
        assert!(TrainConfig { position_lr_final: 0.0, ..Default::default() }.validate().is_err());
    }

    #[test]
    fn settings_that_make_a_step_non_finite_or_ids_overflow_are_refused() {
        for (config, named) in [
            (TrainConfig { adam_eps: 0.0, ..Default::default() }, "adam_eps"),
            (TrainConfig { adam_beta1: 1.0, ..Default::default() }, "adam_beta1"),
            (TrainConfig { adam_beta2: 1.5, ..Default::default() }, "adam_beta2"),
            (TrainConfig { percent_dense: -5.0, ..Default::default() }, "percent_dense"),
            (TrainConfig { noisy_label_tau: f32::NAN, ..Default::default() }, "noisy_label_tau"),
            (TrainConfig { codebook_size: MAX_CODEBOOK_SIZE + 1, ..Default::default() }, "codebook_size"),
            (TrainConfig { background: [f32::INFINITY, 0.0, 0.0], ..Default::default() }, "background"),
        ] {
            let err = config.validate().unwrap_err();
            assert!(err.contains(named), "{named}: {err}");
        }
        assert!(TrainConfig { codebook_size: MAX_CODEBOOK_SIZE, adam_beta1: 0.0, ..Default::default() }.validate().is_ok());
    }

    #[test]
    fn extra_channels_are_whole_vec4s_up_to_the_cap() {
        for ok in [0, 4, 48, MAX_EXTRA_CHANNELS] {
            assert!(TrainConfig { extra_channels: ok, ..Default::default() }.validate().is_ok(), "{ok}");
        }
        for bad in [3, 6, MAX_EXTRA_CHANNELS + 4, 1000] {
            let err = TrainConfig { extra_channels: bad, ..Default::default() }.validate().unwrap_err();
            assert!(err.contains("multiple of 4"), "{bad}: {err}");
        }
    }

    #[test]
    fn schedules() {
        let c = TrainConfig { iterations: 100, ..Default::default() };
        assert!((c.position_lr(0, 2.0) - 3.2e-4).abs() < 1e-9);
        assert!((c.position_lr(100, 2.0) - 3.2e-6).abs() < 1e-10);
        assert_eq!(c.active_sh_degree(0), 0);
        assert_eq!(c.active_sh_degree(2500), 2);
        assert_eq!(c.active_sh_degree(99_999), 3);
    }

    #[test]
    fn json_round_trip_and_partial_files() {
        let c = TrainConfig::default();
        let back: TrainConfig = serde_json::from_str(&serde_json::to_string(&c).unwrap()).unwrap();
        assert_eq!(c, back);
        let partial: TrainConfig = serde_json::from_str(r#"{"iterations": 7}"#).unwrap();
        assert_eq!(partial.iterations, 7);
        assert!(serde_json::from_str::<TrainConfig>(r#"{"iteratons": 7}"#).is_err());
    }
}
