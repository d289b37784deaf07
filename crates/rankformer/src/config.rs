//! The model configuration (the reference config is the default).

use nn::{Activation, AttentionKernel};
use serde::{Deserialize, Serialize};

use crate::anchors::Anchors;
use crate::input::AgentFrame;

/// Sizes and switches of a RankFormer.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ModelConfig {
    /// Model width `d`.
    pub d_model: usize,
    /// Attention heads `H`.
    pub heads: usize,
    /// Feed-forward hidden width.
    pub ffn: usize,
    /// Encoder layers `L_enc` (each a temporal and, with `spatial`, a spatial block).
    pub enc_layers: usize,
    /// Decoder layers `L_dec`.
    pub dec_layers: usize,
    /// Modes `K`.
    pub k: usize,
    /// Hidden width of the relative-bias MLPs (`7 → hidden → H` and `d → hidden → H`).
    pub bias_hidden: usize,
    /// Observed frames `T_hist`.
    pub obs: usize,
    /// Predicted frames `T_pred`.
    pub pred: usize,
    /// Spatial (inter-agent) attention in the encoder and the ranker (the paper's ablation
    /// switch).
    pub spatial: bool,
    /// Feed-forward nonlinearity.
    pub activation: Activation,
    /// Attention implementation.
    pub kernel: AttentionKernel,
    /// Seconds between frames (scales the constant-velocity base of the trajectories).
    pub dt: f64,
    /// What the decoder's accumulated displacements are added to.
    pub trajectory_base: TrajectoryBase,
    /// The paper's "ordered residual" reading: mode k's trajectory is mode k−1's plus the
    /// k-th decoded residual (a cumulative sum over the ordered modes). Off: every mode is
    /// decoded independently.
    pub ordered_modes: bool,
    /// The frame of each agent's own states and predictions.
    pub agent_frame: AgentFrame,
    /// The paper's "separating the process of predicting trajectories and their
    /// probabilities": `L_prob` trains the path ranker only (its inputs from the trajectory
    /// branch — `H_enc`, `X̄`, `E` — are detached). Off: `L_prob` also shapes the encoder,
    /// decoder and intentions.
    pub separate_ranker: bool,
    /// Not in the paper: the ranker also reads each mode's proposed path `Ŷ_k` (detached)
    /// through an MLP (`ranker.path`, 2·T_pred → d → d) added to `Z`. Off by default (what was
    /// measured: `docs/training.md`).
    pub ranker_sees_paths: bool,
    /// How the trajectory decoder lays out its queries (the paper's per-step tokens, or one
    /// token per mode).
    pub decoder: DecoderKind,
    /// The network: the RankFormer, or the learned baseline that reads only the agent's own
    /// observed states.
    pub architecture: Architecture,
    /// Not in the paper: the trajectory decoder also cross-attends to each decoded agent's
    /// nearest `neighbours` agents at its last observed frame, one token each (their encoded
    /// history plus an MLP of their position and motion in the agent's own frame,
    /// `decoder.neighbour`). 0 (the default, and the paper's): the decoder reads the
    /// agent's own history only. Pedestrians gain from 8 (`scripts/eth_ucy.toml`), vehicles
    /// lose (`docs/paper-map.md`).
    pub neighbours: usize,
    /// Not in the paper: in training only, each decoded agent's neighbour token is masked
    /// out of the decoder's memory with this probability (drawn per agent and token from
    /// the pass's seeded generator), so that the decoder cannot lean on the neighbours of
    /// the training crowds alone. 0 (the default): no dropout. Inference never drops.
    pub neighbour_dropout: f64,
    /// Not in the paper: residual dropout in every attention block (encoder, decoder,
    /// ranker): in training only, each sub-layer's output is dropped at this rate before it
    /// is added to the stream (`nn::BlockConfig::dropout`). 0 (the default): none. The
    /// step-memory estimate (`crate::memory`) does not count its masks (one per sub-layer
    /// output), so with it on a step needs somewhat more than the estimate says.
    pub dropout: f64,
    /// What each decoded agent's query tokens start from (before `e_k` is added).
    pub decoder_query: DecoderQuery,
    /// Not in the paper: whether each mode is a residual to a k-means prototype of the
    /// training futures (`decoder.anchors`), and which mode a target trains.
    pub anchors: Anchors,
    /// Not in the paper: with `anchors` and `speed_residuals`, the anchors are in the
    /// residuals' units (each agent's observed speed `σ_i`, EigenTrajectory's and
    /// SingularTrajectory's scale-normalised space): mode `k` is the base plus
    /// `σ_i·(a_k + r_ik)`, and the k-means runs over the futures' residuals divided by `σ_i`.
    /// Off (the default): the anchors are in the agent frame's units, added to the base.
    pub speed_anchors: bool,
    /// Not in the paper: predict every window also reflected (`y → −y`) and average the two
    /// predictions, modes paired by distance (`crate::mirror_average`). Inference only:
    /// predictions become exactly equivariant to a reflection of the scene, at twice the
    /// cost of a forward pass; training is unchanged (its validation uses it).
    pub mirror_average: bool,
    /// Not in the paper: the decoder's residuals to the trajectory base come out in units of
    /// each agent's mean observed speed `σ_i = max(mean |v_t|, 0.5)` (times seconds), so they
    /// grow with the agent's speed, as a constant-velocity extrapolation does, instead of
    /// being bounded by what the normalised decoder features reach; the inputs stay in the
    /// data's units. Off: residuals in the data's units.
    pub speed_residuals: bool,
    /// Not in the paper: which speed `σ_i` measures the residuals under `speed_residuals`
    /// (and the anchors under `speed_anchors`).
    pub residual_unit: ResidualUnit,
    /// Not in the paper: with the one-token-per-mode decoder, each mode has its own output
    /// layer in the decoder head (`decoder.head.2`, `[K, 2·T_pred, ffn]`), the hidden layer
    /// shared — fixed output slots, as the own-states MLP's — instead of one output layer
    /// for every mode. Off: one shared head.
    pub mode_heads: bool,
    /// Not in the paper: the observed steps whose mean velocity each decoded agent's frame
    /// turns to (under a rotating `agent_frame`) and its constant-velocity base extrapolates,
    /// `(x_T − x_{T−n}) / (n·dt)` over the last `n` observed steps (fewer where the agent was
    /// seen for fewer; `crate::input::observed_velocity`). The states the network reads are
    /// unchanged. 1 (the default, the paper's): the last step alone.
    pub velocity_steps: usize,
    /// Not in the paper: each mode's residual to the trajectory base as `r` coefficients per
    /// axis of a smooth basis over the predicted frames (the polynomials `τ … τ^r` through
    /// the last observed position, `model::residual_basis`), in place of a free value per
    /// frame and axis: a low-rank output space, as EigenTrajectory's. 0 (the default, the
    /// paper's): free residuals.
    pub residual_basis: usize,
}

/// The largest mode count a config may ask for (the inter-modal attention is `K × K` per
/// agent and head).
pub const MAX_MODES: usize = 256;

/// The largest number of `f32` parameters a config may describe (1 GiB of weights; AdamW
/// needs three times that).
pub const MAX_PARAMETERS: usize = 1 << 28;

impl ModelConfig {
    /// The paper's model as the first reproduction built it and PyTorch's `model.py` anchor does
    /// (`scripts/paper.toml`): `K·T_pred` decoder query tokens with a displacement per step,
    /// world axes (translated agent frames, world-frame `Δs_ij`), no decoder neighbour
    /// tokens. What the benchmarks time, for equal work beside PyTorch.
    pub fn paper() -> Self {
        Self {
            decoder: DecoderKind::Steps,
            agent_frame: AgentFrame::Translation,
            neighbours: 0,
            ..Self::default()
        }
    }

    /// The width of each mode's output in the decoder head (and the own-states MLP): `2·r`
    /// basis coefficients under `residual_basis = r`, else one value per predicted frame
    /// and axis (`2·T_pred`).
    pub fn residual_width(&self) -> usize {
        if self.residual_basis > 0 {
            2 * self.residual_basis
        } else {
            2 * self.pred
        }
    }

    /// Checks that a network can be built from the config: every size positive where it
    /// must be, `d_model` a multiple of `heads`, and the sizes within what a CPU process can
    /// hold.
    ///
    /// # Errors
    /// A message naming the field (`model.heads: …`).
    pub fn validate(&self) -> Result<(), String> {
        let bad = |field: &str, why: String| Err(format!("model.{field}: {why}"));
        for (field, v) in [
            ("d_model", self.d_model),
            ("heads", self.heads),
            ("ffn", self.ffn),
            ("k", self.k),
            ("bias_hidden", self.bias_hidden),
            ("obs", self.obs),
            ("pred", self.pred),
        ] {
            if v == 0 {
                return bad(field, "must be at least 1".into());
            }
        }
        if !self.d_model.is_multiple_of(self.heads) {
            return bad(
                "heads",
                format!(
                    "{} heads do not divide d_model = {}",
                    self.heads, self.d_model
                ),
            );
        }
        if self.mode_heads && self.decoder != DecoderKind::Modes {
            return bad(
                "mode_heads",
                "per-mode output layers need the one-token-per-mode decoder \
                 (decoder = \"modes\")"
                    .into(),
            );
        }
        if self.speed_residuals && self.agent_frame == AgentFrame::HeadingSpeed {
            return bad(
                "speed_residuals",
                "agent_frame = \"heading_speed\" already measures every length in units of the \
                 agent's speed; use one or the other"
                    .into(),
            );
        }
        if self.speed_anchors && !(self.speed_residuals && self.anchors.on()) {
            return bad(
                "speed_anchors",
                "anchors in units of the agent's speed need anchored modes (anchors = \"kmeans\" \
                 or \"kmeans_assigned\") and speed_residuals = true"
                    .into(),
            );
        }
        if self.velocity_steps == 0 || self.velocity_steps >= self.obs {
            return bad(
                "velocity_steps",
                format!(
                    "{} steps; a velocity needs 1 to {} of the {} observed frames' steps",
                    self.velocity_steps,
                    self.obs.saturating_sub(1).max(1),
                    self.obs
                ),
            );
        }
        if self.residual_basis > self.pred {
            return bad(
                "residual_basis",
                format!(
                    "{} basis vectors for {} predicted frames; at most one a frame",
                    self.residual_basis, self.pred
                ),
            );
        }
        if self.residual_basis > 0 && self.decoder != DecoderKind::Modes {
            return bad(
                "residual_basis",
                "a basis over the predicted frames needs the one-token-per-mode decoder \
                 (decoder = \"modes\")"
                    .into(),
            );
        }
        if self.k > MAX_MODES {
            return bad("k", format!("{} modes; at most {MAX_MODES}", self.k));
        }
        if self.neighbours > 1024 {
            return bad(
                "neighbours",
                format!("{} neighbour tokens; at most 1024", self.neighbours),
            );
        }
        if !(0.0..1.0).contains(&self.neighbour_dropout) {
            return bad(
                "neighbour_dropout",
                format!(
                    "{} is not a probability in [0, 1) (0: no dropout)",
                    self.neighbour_dropout
                ),
            );
        }
        if !(0.0..1.0).contains(&self.dropout) {
            return bad(
                "dropout",
                format!("{} is not a rate in [0, 1) (0: no dropout)", self.dropout),
            );
        }
        if !(self.dt.is_finite() && self.dt > 0.0) {
            return bad(
                "dt",
                format!("{} is not a positive number of seconds", self.dt),
            );
        }
        let bias = self.bias_parameter_estimate();
        if bias > MAX_PARAMETERS as f64 {
            return bad(
                "bias_hidden",
                format!(
                    "{} hidden units in each relative-bias MLP describe about {bias:.2e} \
                     parameters; at most {:.2e}",
                    self.bias_hidden, MAX_PARAMETERS as f64
                ),
            );
        }
        let params = self.parameter_estimate();
        if params > MAX_PARAMETERS as f64 {
            return bad(
                "d_model",
                format!(
                    "d_model = {}, ffn = {}, {} + {} layers describe about {:.2e} parameters \
                     ({:.1} GiB of f32 weights, four times that to train); at most {:.2e}",
                    self.d_model,
                    self.ffn,
                    self.enc_layers,
                    self.dec_layers,
                    params,
                    params * 4.0 / (1u64 << 30) as f64,
                    MAX_PARAMETERS as f64
                ),
            );
        }
        Ok(())
    }

    /// A lower bound of the parameter count (in `f64`, so no size can overflow it): the
    /// projections and feed-forward layers of one attention block per encoder and decoder
    /// layer (RankFormer), or the two hidden layers of the paths MLP (own-states MLP). A
    /// checkpoint holding fewer weights than this cannot belong to its config, which is
    /// found before a model of that size is built.
    pub(crate) fn parameter_lower_bound(&self) -> f64 {
        let (d, f) = (self.d_model as f64, self.ffn as f64);
        match self.architecture {
            Architecture::Rankformer => {
                (self.enc_layers + self.dec_layers) as f64 * (4.0 * d * d + 2.0 * d * f)
            }
            Architecture::OwnMlp => f * f + f * 2.0 * (self.k * self.pred) as f64,
        }
    }

    /// An upper estimate of the parameter count (in `f64`, so no size can overflow it).
    pub(crate) fn parameter_estimate(&self) -> f64 {
        let (d, f) = (self.d_model as f64, self.ffn as f64);
        let block = 8.0 * d * d + 2.0 * d * f + 8.0 * d + f;
        let blocks = 2.0 * self.enc_layers as f64 + self.dec_layers as f64 + 3.0;
        let io = (self.k as f64 + 2.0 * self.pred as f64 + 16.0 * self.obs as f64) * (d + f)
            + self.k as f64 * 2.0 * self.pred as f64 * f;
        blocks * block + io + 4.0 * d * d + self.bias_parameter_estimate()
    }

    /// An upper estimate of the relative-bias MLPs' parameters (`7 → h → H` in every encoder
    /// layer's spatial block, `7 → h → H` and `d → h → H` in the ranker; `h = bias_hidden`),
    /// in `f64`.
    fn bias_parameter_estimate(&self) -> f64 {
        let (h, heads) = (self.bias_hidden as f64, self.heads as f64);
        let widest = (self.d_model as f64).max(trajdata::scene::STATE_DIM as f64);
        (self.enc_layers as f64 + 2.0) * ((widest + 1.0) * h + (h + 1.0) * heads)
    }
}

/// The trajectory decoder's query layout.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DecoderKind {
    /// The paper's: `K × T_pred` query tokens (intention `e_k` plus a step encoding),
    /// self-attention along the steps of each mode, cross-attention to the agent's encoded
    /// history, a 2-D displacement per step summed over the steps.
    #[default]
    Steps,
    /// One query token per mode (`e_k` plus the agent's last state): self-attention across
    /// the `K` modes of an agent, cross-attention to its encoded history, and an MLP head
    /// (`d → ffn → 2·T_pred`) that emits the whole path at once. `T_pred` times fewer decoder
    /// tokens, and the modes see each other while they are proposed.
    Modes,
}

/// What the trajectory decoder's query tokens are made from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DecoderQuery {
    /// `decoder.input(s_i,T)`: an MLP of the agent's last observed state (`7 → d → d`).
    #[default]
    LastState,
    /// `decoder.input` of the agent's whole observed history, flattened (`T·8 → d → d`:
    /// per frame the state and a presence bit), what the own-states MLP baseline reads: a
    /// short path from the exact observed values to the proposals, beside the encoder's.
    History,
}

/// Which network a configuration builds.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Architecture {
    /// The RankFormer: encoder, trajectory decoder, path ranker.
    #[default]
    Rankformer,
    /// The learned baseline: an MLP over the agent's own observed states only (no
    /// neighbours, no attention), flattened `T × 8` (the state and a presence bit) →
    /// `ffn → ffn → K·2·T_pred` paths and `ffn → K` mode scores. Trained by the same loss,
    /// in the same agent frame and on the same budget as the RankFormer, it measures what
    /// the transformer adds.
    OwnMlp,
}

/// The speed `σ_i` (at least [`crate::input::MIN_SCALE_SPEED`]) that is the unit of each
/// decoded agent's residuals under `model.speed_residuals`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ResidualUnit {
    /// The mean of the agent's observed speeds `|v_t|`.
    #[default]
    MeanSpeed,
    /// The speed of the constant-velocity base (`ModelInput::base_velocity`, the last
    /// observed step's under `velocity_steps = 1`): SingularTrajectory's normaliser, so the
    /// whole prediction scales with what constant velocity extrapolates.
    BaseSpeed,
}

/// The base trajectory the decoder's displacements are relative to.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TrajectoryBase {
    /// The last observed position (what the PyTorch reference does).
    LastPosition,
    /// Constant-velocity extrapolation from the last observed velocity (a backward
    /// difference of observed frames): the decoder predicts residuals to this physical
    /// prior.
    ConstantVelocity,
}

impl Default for ModelConfig {
    fn default() -> Self {
        Self {
            d_model: 64,
            heads: 4,
            ffn: 256,
            enc_layers: 2,
            dec_layers: 2,
            k: 6,
            bias_hidden: 32,
            obs: 8,
            pred: 12,
            spatial: true,
            activation: Activation::Relu,
            kernel: AttentionKernel::Fused,
            dt: 0.4,
            trajectory_base: TrajectoryBase::ConstantVelocity,
            ordered_modes: false,
            agent_frame: AgentFrame::Heading,
            separate_ranker: false,
            ranker_sees_paths: false,
            decoder: DecoderKind::Modes,
            architecture: Architecture::Rankformer,
            neighbours: 0,
            decoder_query: DecoderQuery::LastState,
            anchors: Anchors::None,
            speed_anchors: false,
            mirror_average: false,
            speed_residuals: false,
            residual_unit: ResidualUnit::MeanSpeed,
            neighbour_dropout: 0.0,
            dropout: 0.0,
            mode_heads: false,
            velocity_steps: 1,
            residual_basis: 0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn error(change: impl FnOnce(&mut ModelConfig)) -> String {
        let mut c = ModelConfig::default();
        change(&mut c);
        c.validate().expect_err("an invalid config")
    }

    #[test]
    fn the_paper_config_file_is_the_paper_constructor() {
        let text = std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../scripts/paper.toml"
        ))
        .expect("scripts/paper.toml");
        let run = crate::train::RunConfig::from_toml(&text).expect("a valid config");
        assert_eq!(run.model, ModelConfig::paper());
    }

    #[test]
    fn configs_a_network_cannot_be_built_from_name_their_field() {
        assert!(ModelConfig::default().validate().is_ok());
        assert!(error(|c| c.d_model = 0).starts_with("model.d_model:"));
        assert!(error(|c| c.heads = 0).starts_with("model.heads:"));
        assert!(error(|c| c.d_model = 66).starts_with("model.heads: 4 heads do not divide"));
        assert!(error(|c| c.ffn = 0).starts_with("model.ffn:"));
        assert!(error(|c| c.k = 1000).starts_with("model.k: 1000 modes"));
        assert!(error(|c| c.dt = f64::NAN).starts_with("model.dt:"));
        let huge = error(|c| c.d_model = 100_000);
        assert!(
            huge.starts_with("model.d_model:") && huge.contains("GiB"),
            "{huge}"
        );
        // The estimate bounds the real count from above for the default model.
        let mut store = nn::ParamStore::<f32>::new();
        let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(0);
        crate::RankFormer::new(&mut store, &ModelConfig::default(), &mut rng);
        let real = store.num_elements() as f64;
        let estimate = ModelConfig::default().parameter_estimate();
        assert!(
            estimate >= real && estimate < 3.0 * real,
            "{estimate} vs {real}"
        );
        assert!(error(|c| c.neighbour_dropout = 1.0).starts_with("model.neighbour_dropout:"));
        assert!(error(|c| c.neighbour_dropout = -0.1).starts_with("model.neighbour_dropout:"));
        assert!(error(|c| c.dropout = 1.0).starts_with("model.dropout:"));
        assert!(error(|c| c.speed_anchors = true).starts_with("model.speed_anchors:"));
        // (The fuzz campaign found one of 2³² hidden units: a 120 GB allocation at build.)
        assert!(error(|c| c.bias_hidden = 1 << 30).starts_with("model.bias_hidden:"));
        assert!(
            error(|c| {
                c.speed_anchors = true;
                c.anchors = Anchors::Kmeans;
            })
            .starts_with("model.speed_anchors:")
        );
        let speed_anchored = ModelConfig {
            speed_anchors: true,
            speed_residuals: true,
            anchors: Anchors::Kmeans,
            ..ModelConfig::default()
        };
        assert_eq!(speed_anchored.validate(), Ok(()));
        assert!(error(|c| c.residual_basis = 13).starts_with("model.residual_basis: 13 basis"));
        let steps = error(|c| {
            c.residual_basis = 4;
            c.decoder = DecoderKind::Steps;
        });
        assert!(
            steps.starts_with("model.residual_basis: a basis"),
            "{steps}"
        );
        let ok = ModelConfig {
            residual_basis: 12,
            ..ModelConfig::default()
        };
        assert_eq!(ok.validate(), Ok(()));
        assert_eq!(ok.residual_width(), 24);
        assert_eq!(ModelConfig::default().residual_width(), 24);
        assert!(
            error(|c| {
                c.mode_heads = true;
                c.decoder = DecoderKind::Steps;
            })
            .starts_with("model.mode_heads:")
        );
    }

    /// The checkpoint loader's bounds hold the real parameter count of every network shape a
    /// config can describe.
    #[test]
    fn parameter_bounds_hold_the_real_count() {
        let variants: Vec<fn(&mut ModelConfig)> = vec![
            |_| {},
            |c| *c = ModelConfig::paper(),
            |c| c.architecture = Architecture::OwnMlp,
            |c| {
                c.architecture = Architecture::OwnMlp;
                c.k = 20;
                c.ffn = 16;
            },
            |c| c.neighbours = 8,
            |c| c.separate_ranker = true,
            |c| c.ranker_sees_paths = true,
            |c| c.decoder_query = DecoderQuery::History,
            |c| c.anchors = Anchors::Kmeans,
            |c| c.spatial = false,
            |c| {
                c.mode_heads = true;
                c.k = 20;
            },
            |c| {
                c.enc_layers = 1;
                c.dec_layers = 3;
                c.k = 20;
            },
            |c| {
                c.d_model = 8;
                c.heads = 1;
                c.ffn = 4;
                c.bias_hidden = 1;
                c.k = 1;
            },
        ];
        for (i, variant) in variants.into_iter().enumerate() {
            let mut config = ModelConfig::default();
            variant(&mut config);
            let mut store = nn::ParamStore::<f32>::new();
            let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(0);
            crate::RankFormer::new(&mut store, &config, &mut rng);
            let real = store.num_elements() as f64;
            let (low, high) = (config.parameter_lower_bound(), config.parameter_estimate());
            assert!(
                low <= real && real <= high,
                "variant {i}: {real} parameters outside [{low}, {high}]"
            );
        }
    }
}
