//! Training hyper-parameters and the resolved configuration of a run.

use serde::{Deserialize, Serialize};

use crate::config::ModelConfig;
use crate::loss::TrajDistance;

/// The most positions `train.obs_noise_exact` may keep: far beyond any observation length.
const MAX_NOISE_EXACT: usize = 1000;

/// How a run trains. Every field has a default; a TOML `[train]` table overrides any of
/// them.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainConfig {
    /// Seed of initialisation, shuffling, augmentation and dropout.
    pub seed: u64,
    /// Passes over the training windows (an upper bound when `max_minutes` is set).
    pub epochs: u64,
    /// Wall-clock budget in minutes: the step count is planned from the measured speed of
    /// the first steps so that the schedules end within it; training also stops when the
    /// budget is spent.
    pub max_minutes: Option<f64>,
    /// Windows per optimiser step.
    pub batch_scenes: usize,
    /// Agents kept per training window (targets always; nearest-first context beyond the
    /// cap is dropped). `None` keeps all. Validation and test never cap.
    pub max_agents: Option<usize>,
    /// Peak learning rate.
    pub lr: f64,
    /// Linear warm-up steps.
    pub warmup_steps: u64,
    /// Final learning rate of the cosine decay, as a fraction of `lr`.
    pub final_lr_fraction: f64,
    /// AdamW decoupled weight decay (not on LayerNorm gains and biases).
    pub weight_decay: f64,
    /// Global gradient-norm clip.
    pub clip_norm: f64,
    /// ε of the ε-greedy winner-takes-all mixing at the start.
    pub eps_start: f64,
    /// Fraction of the planned steps over which ε falls linearly to 0.
    pub eps_anneal_fraction: f64,
    /// How `L_traj` spreads each target's weight over the modes while ε falls: the paper's
    /// ε-greedy mix, or (not in the paper) evolving winner-takes-all.
    pub winner_mixing: WinnerMixing,
    /// Not in the paper: weight `λ` of the top-1 term of `L_traj` (the ranker's most probable
    /// mode trained on every target, `loss::Mixing`); 0: the paper's loss.
    pub top1_weight: f64,
    /// Weight α of `L_prob`.
    pub alpha: f64,
    /// How `d_ik` measures a mode against the truth (`mse`, the paper's; or `l2`).
    pub traj_distance: TrajDistance,
    /// Weight of the last step's distance added to `d_ik` (`d_ik = ADE + w·FDE`; 0: the
    /// paper's).
    pub endpoint_weight: f64,
    /// Not in the paper: weight `w` of the diversity term `L_div` over each target's modes
    /// (`crate::diversity`, AgentFormer's DLow repulsion); 0 (the default): none.
    pub diversity_weight: f64,
    /// `σ` of the diversity term, metres² of squared path distance summed over the
    /// predicted steps (default 4: pairs whose steps lie about 0.6 m apart feel `1/e` of
    /// the push of identical paths).
    pub diversity_sigma: f64,
    /// Unset: `L_prob` teaches the ranker the winner (the paper's). A temperature τ (in the
    /// units of `d_ik`): the soft target `softmax_k(−d_ik/τ)` instead (`rankformer_loss`).
    pub ranker_temperature: Option<f64>,
    /// Rotate every training scene by a random angle about its reference point.
    pub rotate: bool,
    /// Reflect each training scene across a line through its reference point with
    /// probability ½ (`y → −y`, before any rotation).
    pub mirror: bool,
    /// Not in the paper: the largest factor of a random scaling of each training scene about
    /// its reference point, log-uniform in `[1/scale_augment, scale_augment]` (every length,
    /// speed and acceleration times the factor: the same scene walked faster or slower).
    /// 1 (the default): no scaling.
    pub scale_augment: f64,
    /// Not in the paper: the largest rate of a random change of pace of each training
    /// window (`trajdata::pace`: the same paths walked faster or slower, the distances
    /// between agents as recorded), one of seven rates evenly spaced in log rate over
    /// `[1/pace_augment, pace_augment]`, the recorded pace among them. A window played
    /// backwards, or one whose paced version has too few targets, keeps the recorded pace.
    /// 1 (the default): no change of pace.
    pub pace_augment: f64,
    /// Not in the paper: each training target's weight in the loss is `n^(−window_balance)`,
    /// `n` the targets of its window (`crate::loss::rankformer_loss_balanced`; each shard's
    /// and rank's share of the batch weighted alike), so that the crowds of a dense recording
    /// do not outweigh the few walkers of a sparse one. 0 (the default, the paper's): every
    /// target counts the same; 1: every window counts the same.
    pub window_balance: f64,
    /// Not in the paper: the fewest future frames of a partial training target
    /// (`trajdata::partial`): an agent seen in every observed frame of a training window who
    /// leaves the view after at least this many future frames is trained on those frames.
    /// Validation and evaluation score whole futures only. 0 (the default): the protocol's
    /// targets alone.
    pub partial_targets: usize,
    /// Not in the paper: the fewest target agents of a *training* window (unset: the data's
    /// own cut, 2 for ETH/UCY as the sgan protocol has it, 1 for vehicles). 1 also trains on
    /// the windows where one agent alone is seen in every frame. Validation,
    /// evaluation and `tune-ranker` keep the data's cut.
    pub min_targets: Option<usize>,
    /// Not in the paper: the probability that a training window is played backwards in time
    /// (`trajdata::reversal`: the same frames with the future as the past, cut from the
    /// time-reversed recording). 0 (the default): never.
    pub reverse_augment: f64,
    /// Not in the paper: the standard deviation (the data's length units, each axis) of
    /// Gaussian noise added to the observed positions of every agent of a training window,
    /// each agent's last observed position excepted (`trajdata::jitter`: the targets stay as
    /// recorded; the velocities, accelerations and headings the model reads become noisy).
    /// `tune-ranker` does not jitter. 0 (the default): none.
    pub obs_noise: f64,
    /// Not in the paper: how many of each agent's last observed positions `obs_noise`
    /// leaves as recorded (at least 1, the default: the origin of the agent's frame and
    /// future). 3 keeps the velocity and acceleration at the last observed frame exact, so
    /// that only the older history is noisy.
    pub obs_noise_exact: usize,
    /// The validation figure that picks `best.safetensors`.
    pub select: Selection,
    /// Shards of each training batch, each with its own forward and backward on its own
    /// tape, run in parallel on the rayon workers and added in shard order: the shards, not
    /// the thread count, fix the numbers (1 or 2 threads give the same run). Default 4:
    /// more shards than threads even out unequal shards, and smaller tapes run faster even
    /// on one thread (`docs/benchmarks.md`, session 27).
    pub shards: usize,
    /// Windows per forward pass in validation and evaluation.
    pub eval_batch_scenes: usize,
    /// Seconds between mid-epoch checkpoints of the resumable state (0: after every step);
    /// a checkpoint is also written at the end of every epoch.
    pub checkpoint_seconds: f64,
    /// Not in the paper: the decay `β` of an exponential moving average of the weights
    /// (`nn::optim::WeightAverage`), updated after every step; validation, `best` and the
    /// run's predictions use the averaged weights. 0 (the default): no averaging.
    pub ema_decay: f64,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            seed: 0,
            epochs: 10,
            max_minutes: None,
            batch_scenes: 8,
            max_agents: Some(32),
            lr: 1e-3,
            warmup_steps: 100,
            final_lr_fraction: 0.05,
            weight_decay: 1e-4,
            clip_norm: 1.0,
            eps_start: 0.5,
            eps_anneal_fraction: 0.5,
            winner_mixing: WinnerMixing::EpsGreedy,
            top1_weight: 0.0,
            alpha: 1.0,
            traj_distance: TrajDistance::L2,
            endpoint_weight: 0.0,
            diversity_weight: 0.0,
            diversity_sigma: 4.0,
            ranker_temperature: None,
            rotate: false,
            mirror: false,
            scale_augment: 1.0,
            pace_augment: 1.0,
            partial_targets: 0,
            window_balance: 0.0,
            min_targets: None,
            reverse_augment: 0.0,
            obs_noise: 0.0,
            obs_noise_exact: 1,
            select: Selection::Top1Ade,
            shards: 4,
            eval_batch_scenes: 32,
            checkpoint_seconds: 60.0,
            ema_decay: 0.0,
        }
    }
}

impl TrainConfig {
    /// How the loss measures `d_ik`.
    pub fn distance(&self) -> crate::loss::DistanceSpec {
        crate::loss::DistanceSpec {
            kind: self.traj_distance,
            endpoint_weight: self.endpoint_weight,
        }
    }

    /// The diversity term of the loss, if its weight is not 0.
    pub fn diversity(&self) -> Option<crate::diversity::Diversity> {
        (self.diversity_weight > 0.0).then_some(crate::diversity::Diversity {
            weight: self.diversity_weight,
            sigma: self.diversity_sigma,
        })
    }

    /// The loss's mixing at ε (the ε schedule's value at a step): ε, the top-1 weight and,
    /// under [`WinnerMixing::Evolving`], the fraction `ε/ε_start` whose `round(K^f)`
    /// nearest modes share `L_traj` (0, the winner alone, when `eps_start` is 0).
    pub fn mixing_at(&self, eps: f64) -> crate::loss::Mixing {
        let nearest = match self.winner_mixing {
            WinnerMixing::EpsGreedy => None,
            WinnerMixing::Evolving if self.eps_start > 0.0 => {
                Some((eps / self.eps_start).clamp(0.0, 1.0))
            }
            WinnerMixing::Evolving => Some(0.0),
        };
        crate::loss::Mixing {
            eps,
            nearest,
            top1_weight: self.top1_weight,
        }
    }

    /// ε at `step` (0-based) of `total` planned steps.
    pub fn eps_at(&self, step: u64, total: u64) -> f64 {
        let span = (self.eps_anneal_fraction * total as f64).max(1.0);
        self.eps_start * (1.0 - step as f64 / span).max(0.0)
    }

    /// Checks values that would make training meaningless.
    ///
    /// # Errors
    /// A message naming the field.
    pub fn validate(&self) -> Result<(), String> {
        let bad = |field: &str, why: &str| Err(format!("train.{field}: {why}"));
        if self.batch_scenes == 0 {
            return bad("batch_scenes", "must be at least 1");
        }
        if self.shards == 0 {
            return bad("shards", "must be at least 1");
        }
        if self.eval_batch_scenes == 0 {
            return bad("eval_batch_scenes", "must be at least 1");
        }
        if self.epochs == 0 {
            return bad("epochs", "must be at least 1");
        }
        if self.epochs > 1_000_000 {
            return bad(
                "epochs",
                "at most 1000000 (with --max-minutes the budget decides)",
            );
        }
        if !(self.lr.is_finite() && self.lr > 0.0) {
            return bad("lr", "must be a positive number");
        }
        if let Some(m) = self.max_minutes
            && !(m.is_finite() && m > 0.0)
        {
            return bad("max_minutes", "must be a positive number");
        }
        if let Some(tau) = self.ranker_temperature
            && !(tau.is_finite() && tau > 0.0)
        {
            return bad("ranker_temperature", "must be a positive number");
        }
        if !(self.diversity_sigma.is_finite() && self.diversity_sigma > 0.0) {
            return bad("diversity_sigma", "must be a positive number (metres²)");
        }
        if self.min_targets == Some(0) {
            return bad(
                "min_targets",
                "must be at least 1 (unset: the data's own cut)",
            );
        }
        if self.max_agents == Some(0) {
            return bad("max_agents", "must be at least 1");
        }
        if !(0.0..=1.0).contains(&self.eps_start) {
            return bad("eps_start", "must lie in [0, 1]");
        }
        if !(0.0..=1.0).contains(&self.final_lr_fraction) {
            return bad("final_lr_fraction", "must lie in [0, 1]");
        }
        for (field, v) in [
            ("weight_decay", self.weight_decay),
            ("clip_norm", self.clip_norm),
            ("alpha", self.alpha),
            ("endpoint_weight", self.endpoint_weight),
            ("top1_weight", self.top1_weight),
            ("diversity_weight", self.diversity_weight),
            ("eps_anneal_fraction", self.eps_anneal_fraction),
            ("checkpoint_seconds", self.checkpoint_seconds),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return bad(field, "must be a non-negative number");
            }
        }
        if !(0.0..1.0).contains(&self.ema_decay) {
            return bad(
                "ema_decay",
                "must lie in [0, 1) (0: no averaging; 0.999 averages about the last 1000 steps)",
            );
        }
        if !(self.scale_augment.is_finite() && (1.0..=10.0).contains(&self.scale_augment)) {
            return bad(
                "scale_augment",
                "must lie in [1, 10] (1: no scaling; 1.5 draws factors between 1/1.5 and 1.5)",
            );
        }
        if !(self.pace_augment.is_finite() && (1.0..=4.0).contains(&self.pace_augment)) {
            return bad(
                "pace_augment",
                "must lie in [1, 4] (1: the recorded pace; 1.6 walks between 1/1.6 and 1.6 \
                 times as fast)",
            );
        }
        if !(self.obs_noise.is_finite()
            && (0.0..=trajdata::jitter::MAX_SIGMA).contains(&self.obs_noise))
        {
            return bad(
                "obs_noise",
                "must lie in [0, 10] (the standard deviation of the noise, in the data's length \
                 units; 0: none)",
            );
        }
        if !(0.0..=1.0).contains(&self.window_balance) {
            return bad(
                "window_balance",
                "is not an exponent in [0, 1] (0: every target counts the same, 1: every \
                 window)",
            );
        }
        if !(1..=MAX_NOISE_EXACT).contains(&self.obs_noise_exact) {
            return bad(
                "obs_noise_exact",
                "must lie in [1, 1000] (the last observed positions of each agent that the \
                 observation noise leaves as recorded)",
            );
        }
        if !(0.0..=1.0).contains(&self.reverse_augment) {
            return bad(
                "reverse_augment",
                "must lie in [0, 1] (the probability that a training window is played backwards)",
            );
        }
        if self.clip_norm == 0.0 {
            return bad(
                "clip_norm",
                "must be positive: 0 would scale every gradient to zero and train nothing \
                 (a large value turns clipping off)",
            );
        }
        Ok(())
    }
}

/// How `L_traj` weights the modes of each target while ε anneals.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WinnerMixing {
    /// The paper's: the winner `1 − ε + ε/K`, every other mode `ε/K`.
    #[default]
    EpsGreedy,
    /// Evolving winner-takes-all (Makansi et al., CVPR 2019): the `round(K^(ε/ε_start))`
    /// modes nearest the target share its weight equally, all K at the start, the winner
    /// alone once ε reaches 0, halving at equal intervals in between. The ranker's target
    /// stays the ε-greedy winner.
    Evolving,
}

/// Which validation figure picks the best checkpoint (lower is better for both).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Selection {
    /// Top-1 ADE: the most probable mode's error (a single prediction).
    #[default]
    Top1Ade,
    /// minADE_K: each target's best mode (what a best-of-K table reports).
    MinAde,
}

impl Selection {
    /// The figure of `m` this selection minimises.
    pub fn of(self, m: &trajdata::metrics::Metrics) -> f64 {
        match self {
            Selection::Top1Ade => m.top1_ade,
            Selection::MinAde => m.min_ade,
        }
    }

    /// The figure's name as printed.
    pub fn name(self) -> &'static str {
        match self {
            Selection::Top1Ade => "top-1 ADE",
            Selection::MinAde => "minADE",
        }
    }
}

/// Everything a run was configured with: written to the run directory as `config.toml` and
/// into every checkpoint's metadata.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunConfig {
    /// The network.
    #[serde(default)]
    pub model: ModelConfig,
    /// The training.
    #[serde(default)]
    pub train: TrainConfig,
    /// The data the run reads, as the command line gave it (opaque to this crate).
    #[serde(default)]
    pub data: toml::Table,
}

impl RunConfig {
    /// Parses a TOML config (`[model]`, `[train]`, `[data]` tables, each optional).
    ///
    /// # Errors
    /// The TOML error, which names the line and the key.
    pub fn from_toml(text: &str) -> Result<Self, String> {
        toml::from_str(text).map_err(|e| e.to_string())
    }

    /// The config as TOML.
    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("a RunConfig always serialises")
    }

    /// The fields where `self` and `other` differ, as `section.field: a ≠ b`.
    pub fn differences(&self, other: &Self) -> Vec<String> {
        let (a, b) = (
            toml::Table::try_from(self).expect("serialisable"),
            toml::Table::try_from(other).expect("serialisable"),
        );
        let mut out = Vec::new();
        for section in ["model", "train", "data"] {
            let empty = toml::Table::new();
            let ta = a.get(section).and_then(|v| v.as_table()).unwrap_or(&empty);
            let tb = b.get(section).and_then(|v| v.as_table()).unwrap_or(&empty);
            let mut keys: Vec<&String> = ta.keys().chain(tb.keys()).collect();
            keys.sort();
            keys.dedup();
            for key in keys {
                let (va, vb) = (ta.get(key), tb.get(key));
                if va != vb {
                    let show =
                        |v: Option<&toml::Value>| v.map_or("(unset)".into(), |v| v.to_string());
                    out.push(format!("{section}.{key}: {} ≠ {}", show(va), show(vb)));
                }
            }
        }
        out
    }
}
