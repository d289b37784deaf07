//! The RankFormer network: encoder (temporal and spatial attention with relative-motion
//! bias), trajectory decoder (K intention queries), path ranker (inter-modal attention).
//! Choices where the paper is vague follow `../shared/bench/torch_ref/model.py` so the two
//! can be timed on equal work; `docs/paper-map.md` lists them.

use autograd::{Float, Tensor, Var};
use nn::{
    AttentionBlock, Binding, BlockArgs, BlockConfig, Embedding, LayerNorm, Mlp, ParamId,
    ParamStore, TokenGrid, sinusoidal_encoding,
};
use rand::Rng;
use trajdata::scene::STATE_DIM;

use crate::anchors::{ANCHORS_PARAM, Anchors};
use crate::config::{Architecture, DecoderKind, DecoderQuery, ModelConfig, TrajectoryBase};
use crate::input::{AgentFrame, ModelInput};
use crate::neighbours::{NEIGHBOUR_DIM, nearest_neighbours};
use crate::own_mlp::{FRAME_WIDTH, OwnMlp, own_histories};

/// What the network predicts for the `M` real agents of a batch.
pub struct ModelOutput<T: Float> {
    /// `[M, K, T_pred, 2]` positions relative to each agent's last observed position, in its
    /// frame's axes and the data's units.
    pub traj: Var<T>,
    /// `[M, K]` log-probabilities of the modes.
    pub log_probs: Var<T>,
    /// `[M, K, T_pred, 2]` paths (like `traj`, no gradient) that decide each target's
    /// winner in place of the predictions: the anchored base paths under
    /// [`Anchors::KmeansAssigned`]; `None`, the predictions decide (hard WTA).
    pub winner_paths: Option<Tensor<T>>,
}

/// Which spatial attention layer an interpretation reads.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SpatialLayer {
    /// The path ranker's spatial block (the paper's figure).
    Ranker,
    /// Encoder layer `l`'s spatial block.
    Encoder(usize),
}

/// One spatial attention layer's probabilities and value norms on the `[S·T, N]` grid:
/// `weights` `[S·T, H, N, N]` (query agent, key agent), `value_norms` `[S·T, H, N]`.
pub type SpatialTrace<T> = nn::AttentionTrace<T>;

/// `Δs_ij = s_i − s_j` (world-frame states; in heading frames turned into `i`'s frame) for every pair of agents present in the same
/// scene and frame: the rows the bias MLPs run on, and where each grid cell finds its pair.
struct RelativeStates<T: Float> {
    /// `[P, 7]`.
    ds: Var<T>,
    /// Per cell of `[S·T, N, N]`: its pair's row (pairs with an absent agent name row 0;
    /// they are masked keys or dropped queries, so their bias is never used).
    cell_pairs: Vec<usize>,
}

fn relative_states<T: Float>(
    p: &Binding<T>,
    input: &ModelInput<T>,
    heading_frames: bool,
) -> RelativeStates<T> {
    // In speed-scaled frames each query agent's row is in units of its own speed.
    let (s, n, t) = (input.scenes, input.agents, input.obs);
    let wd = input.world.data();
    let present = |si: usize, a: usize, ti: usize| input.obs_mask[(si * n + a) * t + ti];
    let state =
        |si: usize, a: usize, ti: usize| &wd[((si * n + a) * t + ti) * STATE_DIM..][..STATE_DIM];
    let mut values = Vec::new();
    let mut cell_pairs = vec![0; s * t * n * n];
    for si in 0..s {
        for ti in 0..t {
            for i in (0..n).filter(|&i| present(si, i, ti)) {
                let si_state = state(si, i, ti);
                // In heading frames, Δs_ij is turned into i's frame (and the heading
                // difference wrapped), so that the bias, like every other input, does not
                // change when the whole scene is rotated.
                let angle = input.frame_angle[si * n + i];
                let (sin, cos) = (-angle).sin_cos();
                let unit = input.frame_scale[si * n + i];
                for j in (0..n).filter(|&j| present(si, j, ti)) {
                    cell_pairs[((si * t + ti) * n + i) * n + j] = values.len() / STATE_DIM;
                    let mut ds = [T::ZERO; STATE_DIM];
                    for (c, (&a, &b)) in si_state.iter().zip(state(si, j, ti)).enumerate() {
                        ds[c] = a - b;
                    }
                    if heading_frames {
                        for c in [0, 2, 4] {
                            let (x, y) = (ds[c].to_f64(), ds[c + 1].to_f64());
                            ds[c] = T::from_f64(cos * x - sin * y);
                            ds[c + 1] = T::from_f64(sin * x + cos * y);
                        }
                        let h = ds[6].to_f64();
                        ds[6] = T::from_f64(h.sin().atan2(h.cos()));
                    }
                    if unit != 1.0 {
                        for v in &mut ds[..6] {
                            *v = T::from_f64(v.to_f64() / unit);
                        }
                    }
                    values.extend_from_slice(&ds);
                }
            }
        }
    }
    if values.is_empty() {
        values = vec![T::ZERO; STATE_DIM];
    }
    let rows = values.len() / STATE_DIM;
    RelativeStates {
        ds: p.constant(Tensor::from_vec(values, &[rows, STATE_DIM])),
        cell_pairs,
    }
}

/// `[M, 1, T_pred, 2]`: `v·dt·(t+1)` from each agent's last observed local velocity (the
/// states `[M, 7]` of its last observed frame).
pub(crate) fn constant_velocity_base<T: Float>(
    last_state: &Tensor<T>,
    pred: usize,
    dt: f64,
) -> Tensor<T> {
    let m = last_state.shape()[0];
    let ld = last_state.data();
    Tensor::from_fn(&[m, 1, pred, 2], |f| {
        let (mi, ti, c) = (f / (pred * 2), f / 2 % pred, f % 2);
        ld[mi * STATE_DIM + 2 + c] * T::from_f64(dt * (ti + 1) as f64)
    })
}

/// `[M, K, T_pred, 2]`: each decoded agent's trajectory base plus every anchor (`a`,
/// `[1, K, T_pred, 2]`), in its frame's units.
fn anchored_base<T: Float>(cfg: &ModelConfig, input: &ModelInput<T>, a: &Tensor<T>) -> Tensor<T> {
    let (m, k, pred) = (input.real_agents(), cfg.k, cfg.pred);
    let base = match cfg.trajectory_base {
        TrajectoryBase::ConstantVelocity => {
            constant_velocity_base(&own_histories(input).1, pred, cfg.dt)
        }
        TrajectoryBase::LastPosition => Tensor::zeros(&[m, 1, pred, 2]),
    };
    let (bd, ad) = (base.data(), a.data());
    Tensor::from_fn(&[m, k, pred, 2], |f| {
        let (mi, rest) = (f / (k * pred * 2), f % (pred * 2));
        bd[mi * pred * 2 + rest] + ad[f % (k * pred * 2)]
    })
}

/// The network's layers (parameters live in the `ParamStore` they were built into).
#[derive(Clone, Debug)]
pub struct RankFormer {
    config: ModelConfig,
    net: Network,
    /// `decoder.anchors` (`[K, 2·T_pred]`) when the modes are anchored.
    anchors: Option<ParamId>,
}

/// The layers of the configured architecture.
#[derive(Clone, Debug)]
enum Network {
    Transformer(Box<Transformer>),
    OwnMlp(OwnMlp),
}

/// The RankFormer's layers.
#[derive(Clone, Debug)]
struct Transformer {
    spatial_encoding: Mlp,
    enc_temporal: Vec<AttentionBlock>,
    enc_spatial: Vec<(AttentionBlock, Mlp)>,
    enc_ln: LayerNorm,
    intent: Embedding,
    dec_input: Mlp,
    decoder: Vec<AttentionBlock>,
    dec_ln: LayerNorm,
    head: Mlp,
    neighbour: Option<Mlp>,
    rk_spatial: Option<(AttentionBlock, Mlp)>,
    rk_temporal: AttentionBlock,
    rk_modal: AttentionBlock,
    rk_modal_bias: Mlp,
    rk_ln: LayerNorm,
    score: Mlp,
    rk_path: Option<Mlp>,
}

impl RankFormer {
    /// Builds the network, its parameters drawn from `rng` into `store`.
    pub fn new<T: Float, R: Rng + ?Sized>(
        store: &mut ParamStore<T>,
        config: &ModelConfig,
        rng: &mut R,
    ) -> Self {
        let net = match config.architecture {
            Architecture::Rankformer => {
                Network::Transformer(Box::new(Transformer::new(store, config, rng)))
            }
            Architecture::OwnMlp => Network::OwnMlp(OwnMlp::new(store, config, rng)),
        };
        // Zeros until training sets them from the data (`anchors::kmeans`) and then frozen
        // (the trainer never steps them); a checkpoint holds them.
        let anchors = config.anchors.on().then(|| {
            store.add(
                ANCHORS_PARAM,
                Tensor::zeros(&[config.k, 2 * config.pred]),
                false,
            )
        });
        Self {
            config: config.clone(),
            net,
            anchors,
        }
    }

    /// The anchors' parameter, when the modes are anchored.
    pub fn anchors(&self) -> Option<ParamId> {
        self.anchors
    }

    /// The configuration.
    pub fn config(&self) -> &ModelConfig {
        &self.config
    }

    /// Switches mirror averaging at inference (`model.mirror_average`) on or off; the weights
    /// do not depend on it.
    pub fn set_mirror_average(&mut self, on: bool) {
        self.config.mirror_average = on;
    }

    /// Runs the network on a batch.
    ///
    /// The encoder and the ranker's context run on the `R` real agents only (packed rows
    /// `[R, T, d]`); spatial attention lays them out on a padded `[S·T, N]` grid just for the
    /// attention core. The decoder and ranker run on the `M` decoded agents.
    ///
    /// # Panics
    /// If the batch's observed frames differ from the configuration's.
    #[track_caller]
    pub fn forward<T: Float>(&self, p: &Binding<T>, input: &ModelInput<T>) -> ModelOutput<T> {
        self.forward_traced(p, input, None).0
    }

    /// [`forward`](Self::forward), also returning the attention probabilities and value norms
    /// of one spatial layer (`None` when the model has no spatial attention or `layer` is
    /// `None`).
    ///
    /// # Panics
    /// As `forward`; also if `layer` names an encoder layer the model does not have.
    #[track_caller]
    pub fn forward_traced<T: Float>(
        &self,
        p: &Binding<T>,
        input: &ModelInput<T>,
        layer: Option<SpatialLayer>,
    ) -> (ModelOutput<T>, Option<SpatialTrace<T>>) {
        let cfg = &self.config;
        if let Some(SpatialLayer::Encoder(l)) = layer {
            assert!(
                l < cfg.enc_layers,
                "RankFormer: encoder spatial layer {l} of {}",
                cfg.enc_layers
            );
        }
        assert_eq!(
            input.obs, cfg.obs,
            "RankFormer: batch has {} observed frames, the model {}",
            input.obs, cfg.obs
        );
        let (mut out, trace) = match &self.net {
            Network::Transformer(net) => net.forward_traced(cfg, p, input, layer),
            Network::OwnMlp(net) => (net.forward(cfg, p, input), None),
        };
        let m = input.real_agents();
        if let Some(id) = self.anchors {
            // A parameter (its gradient is the loss's), that training keeps frozen.
            let a = p.var(id).reshape(&[1, cfg.k, cfg.pred, 2]);
            if cfg.anchors == Anchors::KmeansAssigned {
                out.winner_paths = Some(anchored_base(cfg, input, a.value()));
            }
            out.traj = out.traj.add(&a);
        }
        if cfg.agent_frame == AgentFrame::HeadingSpeed {
            // Displacements come out in units of each agent's speed σ_i; back to the data's.
            let units = Tensor::from_fn(&[m, 1, 1, 1], |mi| {
                T::from_f64(input.frame_scale[input.real[mi]])
            });
            out.traj = out.traj.mul(&p.constant(units.clone()));
            if let Some(w) = &mut out.winner_paths {
                let per = cfg.k * cfg.pred * 2;
                for (f, v) in w.data_mut().iter_mut().enumerate() {
                    *v *= units.data()[f / per];
                }
            }
        }
        (out, trace)
    }
}

impl Transformer {
    fn new<T: Float, R: Rng + ?Sized>(
        store: &mut ParamStore<T>,
        config: &ModelConfig,
        rng: &mut R,
    ) -> Self {
        let d = config.d_model;
        let block = |cross| BlockConfig {
            dim: d,
            heads: config.heads,
            ffn: config.ffn,
            activation: config.activation,
            kernel: config.kernel,
            cross,
        };
        let mlp =
            |store: &mut ParamStore<T>, name: &str, i: usize, h: usize, o: usize, rng: &mut R| {
                Mlp::new(store, name, &[i, h, o], nn::Activation::Relu, rng)
            };
        let spatial_encoding = mlp(store, "encoder.spatial_encoding", STATE_DIM, d, d, rng);
        let mut enc_temporal = Vec::new();
        let mut enc_spatial = Vec::new();
        for l in 0..config.enc_layers {
            enc_temporal.push(AttentionBlock::new(
                store,
                &format!("encoder.layers.{l}.temporal"),
                block(false),
                rng,
            ));
            if config.spatial {
                let b = AttentionBlock::new(
                    store,
                    &format!("encoder.layers.{l}.spatial"),
                    block(false),
                    rng,
                );
                let bias = mlp(
                    store,
                    &format!("encoder.layers.{l}.spatial_bias"),
                    STATE_DIM,
                    config.bias_hidden,
                    config.heads,
                    rng,
                );
                enc_spatial.push((b, bias));
            }
        }
        let enc_ln = LayerNorm::new(store, "encoder.ln", d);
        let intent = Embedding::new(store, "decoder.intent", config.k, d, rng);
        let query_width = match config.decoder_query {
            DecoderQuery::LastState => STATE_DIM,
            DecoderQuery::History => config.obs * FRAME_WIDTH,
        };
        let dec_input = mlp(store, "decoder.input", query_width, d, d, rng);
        let decoder = (0..config.dec_layers)
            .map(|l| AttentionBlock::new(store, &format!("decoder.layers.{l}"), block(true), rng))
            .collect();
        let dec_ln = LayerNorm::new(store, "decoder.ln", d);
        let head = match config.decoder {
            DecoderKind::Steps => mlp(store, "decoder.head", d, d, 2, rng),
            DecoderKind::Modes => mlp(store, "decoder.head", d, config.ffn, 2 * config.pred, rng),
        };
        let neighbour = (config.neighbours > 0)
            .then(|| mlp(store, "decoder.neighbour", NEIGHBOUR_DIM, d, d, rng));
        let rk_spatial = config.spatial.then(|| {
            (
                AttentionBlock::new(store, "ranker.spatial", block(false), rng),
                mlp(
                    store,
                    "ranker.spatial_bias",
                    STATE_DIM,
                    config.bias_hidden,
                    config.heads,
                    rng,
                ),
            )
        });
        let rk_temporal = AttentionBlock::new(store, "ranker.temporal", block(false), rng);
        let rk_modal = AttentionBlock::new(store, "ranker.modal", block(false), rng);
        let rk_modal_bias = mlp(
            store,
            "ranker.modal_bias",
            d,
            config.bias_hidden,
            config.heads,
            rng,
        );
        let rk_ln = LayerNorm::new(store, "ranker.ln", d);
        let score = mlp(store, "ranker.score", d, d, 1, rng);
        let rk_path = config
            .ranker_sees_paths
            .then(|| mlp(store, "ranker.path", config.pred * 2, d, d, rng));
        Self {
            spatial_encoding,
            enc_temporal,
            enc_spatial,
            enc_ln,
            intent,
            dec_input,
            decoder,
            dec_ln,
            head,
            neighbour,
            rk_spatial,
            rk_temporal,
            rk_modal,
            rk_modal_bias,
            rk_ln,
            score,
            rk_path,
        }
    }

    /// Spatial attention over agents with the per-head bias `b_ij = MLP(s_i − s_j)`, on the
    /// packed tokens `h` `[R, T, d]` laid out on the `[S·T, N]` grid (absent agents and
    /// frames masked as keys).
    #[allow(clippy::too_many_arguments)]
    fn spatial<T: Float>(
        &self,
        heads: usize,
        p: &Binding<T>,
        block: &AttentionBlock,
        bias_mlp: &Mlp,
        h: &Var<T>,
        pairs: &RelativeStates<T>,
        grid: &TokenGrid,
        padding: &Tensor<bool>,
        trace: bool,
    ) -> (Var<T>, Option<SpatialTrace<T>>) {
        let [r, t, d] = [h.shape()[0], h.shape()[1], h.shape()[2]];
        let n = grid.len;
        // b_ij for the present pairs only [P, H], laid out as [S·T, H, N, N].
        let bias = bias_mlp
            .forward(p, &pairs.ds)
            .index_select(0, &pairs.cell_pairs)
            .reshape(&[grid.n, n, n, heads])
            .permute(&[0, 3, 1, 2]);
        let out = block.forward_grid(
            p,
            &h.reshape(&[r * t, d]),
            grid,
            Some(&bias),
            padding,
            trace,
        );
        (out.out.reshape(&[r, t, d]), out.trace)
    }

    /// The decoder's memory `[M, Lm, d]` and its padding `[M, Lm]`: each decoded agent's
    /// encoded frames `H_enc` (`Lm = T`), followed with `neighbours` by one token per nearest
    /// neighbour, `H_enc` of the neighbour at the agent's last observed frame plus
    /// `decoder.neighbour(features)` (`Lm = T + neighbours`).
    fn decoder_memory<T: Float>(
        &self,
        cfg: &ModelConfig,
        p: &Binding<T>,
        input: &ModelInput<T>,
        h_enc: &Var<T>,
        row_of: &[usize],
        t_pad: &Tensor<bool>,
    ) -> (Var<T>, Tensor<bool>) {
        let (m, t, d) = (input.real_agents(), input.obs, cfg.d_model);
        let decoded_rows: Vec<usize> = input.real.iter().map(|&slot| row_of[slot]).collect();
        let own = h_enc.index_select(0, &decoded_rows);
        let own_pad: Vec<bool> = decoded_rows
            .iter()
            .flat_map(|&row| t_pad.data()[row * t..(row + 1) * t].iter().copied())
            .collect();
        let Some(embed) = &self.neighbour else {
            return (own, Tensor::from_vec(own_pad, &[m, t]));
        };
        let slots = cfg.neighbours;
        let nb = nearest_neighbours(input, slots);
        let rows: Vec<usize> = nb
            .slot
            .iter()
            .enumerate()
            .map(|(q, &js)| row_of[js] * t + input.last_obs[q / slots])
            .collect();
        let tokens = h_enc
            .reshape(&[h_enc.shape()[0] * t, d])
            .index_select(0, &rows)
            .reshape(&[m, slots, d])
            .add(&embed.forward(p, &p.constant(nb.features)));
        let memory = Var::concat(&[&own, &tokens], 1);
        let mut pad = Vec::with_capacity(m * (t + slots));
        for mi in 0..m {
            pad.extend_from_slice(&own_pad[mi * t..(mi + 1) * t]);
            pad.extend_from_slice(&nb.padding.data()[mi * slots..(mi + 1) * slots]);
        }
        (memory, Tensor::from_vec(pad, &[m, t + slots]))
    }

    /// The decoder blocks over queries `y` (attention along `axis`), each cross-attending to
    /// `memory` with its padding, then the decoder's final LayerNorm.
    fn decode<T: Float>(
        &self,
        p: &Binding<T>,
        mut y: Var<T>,
        axis: isize,
        memory: &Var<T>,
        memory_pad: &Tensor<bool>,
    ) -> Var<T> {
        for block in &self.decoder {
            let args = BlockArgs {
                memory: Some(memory),
                memory_padding: Some(memory_pad),
                ..Default::default()
            };
            y = block.forward(p, &y, axis, args).out;
        }
        self.dec_ln.forward(p, &y)
    }

    /// The forward pass (see [`RankFormer::forward_traced`]).
    fn forward_traced<T: Float>(
        &self,
        cfg: &ModelConfig,
        p: &Binding<T>,
        input: &ModelInput<T>,
        layer: Option<SpatialLayer>,
    ) -> (ModelOutput<T>, Option<SpatialTrace<T>>) {
        let mut trace = None;
        let (s, n, t, d, k, pred) = (
            input.scenes,
            input.agents,
            input.obs,
            cfg.d_model,
            cfg.k,
            cfg.pred,
        );
        let m = input.real_agents();
        let r = input.encoded.len();
        let present = |si: usize, a: usize, ti: usize| input.obs_mask[(si * n + a) * t + ti];
        // Packed row of every slot (padding slots have none).
        let mut row_of = vec![usize::MAX; s * n];
        for (row, &slot) in input.encoded.iter().enumerate() {
            row_of[slot] = row;
        }
        // Temporal key padding [R, T]; spatial grid [S·T, N] over the R·T tokens.
        let t_pad = Tensor::from_fn(&[r, t], |i| {
            !input.obs_mask[input.encoded[i / t] * t + i % t]
        });
        let s_pad = Tensor::from_fn(&[s * t, n], |i| {
            let (st, a) = (i / n, i % n);
            row_of[st / t * n + a] == usize::MAX || !present(st / t, a, st % t)
        });
        let grid = TokenGrid {
            n: s * t,
            len: n,
            cell_rows: (0..s * t * n)
                .map(|i| {
                    let (st, a) = (i / n, i % n);
                    match row_of[st / t * n + a] {
                        usize::MAX => 0,
                        row => row * t + st % t,
                    }
                })
                .collect(),
            row_cells: (0..r * t)
                .map(|i| {
                    let slot = input.encoded[i / t];
                    ((slot / n) * t + i % t) * n + slot % n
                })
                .collect(),
        };
        let pe = sinusoidal_encoding::<T>(t + pred, d, 1);
        let pe_obs = p.constant(pe.reshape(&[t + pred, d])).narrow(0, 0, t);
        let pe_pred = p.constant(pe.clone()).narrow(0, t, pred);
        let local = p
            .constant(input.local.reshape(&[s * n, t, STATE_DIM]))
            .index_select(0, &input.encoded);

        // Encoder.
        let mut h = self.spatial_encoding.forward(p, &local).add(&pe_obs);
        let ds = cfg
            .spatial
            .then(|| relative_states(p, input, cfg.agent_frame.rotates()));
        for l in 0..cfg.enc_layers {
            let args = BlockArgs {
                key_padding: Some(&t_pad),
                ..Default::default()
            };
            h = self.enc_temporal[l].forward(p, &h, 1, args).out;
            if let (Some((block, bias)), Some(ds)) = (self.enc_spatial.get(l), &ds) {
                let want = layer == Some(SpatialLayer::Encoder(l));
                let (out, tr) =
                    self.spatial(cfg.heads, p, block, bias, &h, ds, &grid, &s_pad, want);
                h = out;
                trace = trace.or(tr);
            }
        }
        let h_enc = self.enc_ln.forward(p, &h);

        // Trajectory decoder: K intention queries per decoded agent, all modes in parallel.
        let decoded_rows: Vec<usize> = input.real.iter().map(|&slot| row_of[slot]).collect();
        let last_rows: Vec<usize> = decoded_rows
            .iter()
            .zip(&input.last_obs)
            .map(|(&row, &lt)| row * t + lt)
            .collect();
        let last_state = local
            .reshape(&[r * t, STATE_DIM])
            .index_select(0, &last_rows);
        let e = self.intent.all(p);
        let query = match cfg.decoder_query {
            DecoderQuery::LastState => self.dec_input.forward(p, &last_state),
            DecoderQuery::History => self
                .dec_input
                .forward(p, &p.constant(own_histories(input).0)),
        };
        // What the decoder cross-attends to, per decoded agent [M, Lm, d]: its own encoded
        // history, then (with `neighbours`) one token per nearest neighbour.
        let (memory, memory_pad) = self.decoder_memory(cfg, p, input, &h_enc, &row_of, &t_pad);
        let lm = memory.shape()[1];
        // `pooled` [M, K, d]: each mode's decoder features, what the ranker reads.
        let (pooled, mut traj) = match cfg.decoder {
            DecoderKind::Steps => {
                let y = query
                    .reshape(&[m, 1, 1, d])
                    .add(&e.reshape(&[1, k, 1, d]))
                    .add(&pe_pred.reshape(&[1, 1, pred, d]));
                let repeated: Vec<usize> =
                    (0..m).flat_map(|mi| std::iter::repeat_n(mi, k)).collect();
                let memory = memory.index_select(0, &repeated);
                let memory_pad = Tensor::from_fn(&[m * k, lm], |i| {
                    memory_pad.data()[repeated[i / lm] * lm + i % lm]
                });
                let y = self.decode(p, y, 2, &memory, &memory_pad);
                let traj = self.head.forward(p, &y).cumsum(2);
                (y.mean(&[2], false), traj)
            }
            DecoderKind::Modes => {
                let y = query.reshape(&[m, 1, d]).add(&e.reshape(&[1, k, d]));
                let y = self.decode(p, y, 1, &memory, &memory_pad);
                let traj = self.head.forward(p, &y).reshape(&[m, k, pred, 2]);
                (y, traj)
            }
        };
        if cfg.ordered_modes {
            traj = traj.cumsum(1);
        }
        if cfg.trajectory_base == TrajectoryBase::ConstantVelocity {
            traj = traj.add(&p.constant(constant_velocity_base(last_state.value(), pred, cfg.dt)));
        }

        // Path ranker: context at each agent's last observed frame, pooled decoder features,
        // intention embeddings, inter-modal attention with c_kl = MLP(e_k − e_l).
        // With `separate_ranker`, L_prob trains the ranker only: what it reads from the
        // trajectory branch (H_enc, X̄, E) carries no gradient back.
        let cut = |v: &Var<T>| {
            if cfg.separate_ranker {
                v.detach()
            } else {
                v.clone()
            }
        };
        let (y_rank, e_rank) = (cut(&pooled), cut(&e));
        let mut c = cut(&h_enc);
        if let (Some((block, bias)), Some(ds)) = (&self.rk_spatial, &ds) {
            let want = layer == Some(SpatialLayer::Ranker);
            let (out, tr) = self.spatial(cfg.heads, p, block, bias, &c, ds, &grid, &s_pad, want);
            c = out;
            trace = trace.or(tr);
        }
        let args = BlockArgs {
            key_padding: Some(&t_pad),
            ..Default::default()
        };
        let c = self.rk_temporal.forward(p, &c, 1, args).out;
        let c_last = c.reshape(&[r * t, d]).index_select(0, &last_rows);
        let mut z = y_rank
            .add(&c_last.reshape(&[m, 1, d]))
            .add(&e_rank.reshape(&[1, k, d]));
        if let Some(path) = &self.rk_path {
            // Each mode's proposed path itself (detached: ranking does not move it).
            let paths = traj.detach().reshape(&[m, k, pred * 2]);
            z = z.add(&path.forward(p, &paths));
        }
        let e_diff = e_rank.reshape(&[k, 1, d]).sub(&e_rank.reshape(&[1, k, d]));
        let modal_bias = self
            .rk_modal_bias
            .forward(p, &e_diff)
            .permute(&[2, 0, 1])
            .reshape(&[1, cfg.heads, k, k]);
        let z = self
            .rk_modal
            .forward(
                p,
                &z,
                1,
                BlockArgs {
                    bias: Some(&modal_bias),
                    ..Default::default()
                },
            )
            .out;
        let logits = self
            .score
            .forward(p, &self.rk_ln.forward(p, &z))
            .reshape(&[m, k]);
        let out = ModelOutput {
            traj,
            log_probs: logits.log_softmax(-1),
            winner_paths: None,
        };
        (out, trace)
    }
}
