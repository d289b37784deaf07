//! The trajectory decoder: `K` intention queries per decoded agent,
//! `y_k = dec_input(query) + e_k`, cross-attending to the agent's encoded history (and its
//! nearest neighbours' tokens), then a head that emits each mode's path.

use autograd::{Float, Tensor, Var};
use nn::{Binding, BlockArgs};
use rand::RngExt;
use trajdata::scene::STATE_DIM;

use super::{Pass, Transformer};
use crate::config::{DecoderKind, DecoderQuery, ModelConfig};
use crate::input::ModelInput;
use crate::model::layout::BatchLayout;
use crate::model::on_trajectory_base;
use crate::neighbours::nearest_neighbours;
use crate::own_mlp::own_histories;

/// The decoder's proposals and what the ranker reads of them.
pub(super) struct Proposals<T: Float> {
    /// `[M, K, T_pred, 2]` paths relative to each agent's last observed position.
    pub traj: Var<T>,
    /// `[M, K, d]` each mode's decoder features (`X̄`).
    pub pooled: Var<T>,
    /// `[K, d]` the intention embeddings `E`.
    pub intentions: Var<T>,
}

impl Transformer {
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
        layout: &BatchLayout,
    ) -> (Var<T>, Tensor<bool>) {
        let (m, t, d) = (input.real_agents(), input.obs, cfg.d_model);
        let (row_of, t_pad) = (&layout.row_of, &layout.t_pad);
        let own = h_enc.index_select(0, &layout.decoded_rows);
        let own_pad: Vec<bool> = layout
            .decoded_rows
            .iter()
            .flat_map(|&row| t_pad.data()[row * t..(row + 1) * t].iter().copied())
            .collect();
        let Some(embed) = &self.neighbour else {
            return (own, Tensor::from_vec(own_pad, &[m, t]));
        };
        let slots = cfg.neighbours;
        let mut nb = nearest_neighbours(input, slots);
        if p.training() && cfg.neighbour_dropout > 0.0 {
            let mut rng = p.rng();
            for masked in nb.padding.data_mut().iter_mut().filter(|m| !**m) {
                *masked = rng.random::<f64>() < cfg.neighbour_dropout;
            }
        }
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

    /// The `K` proposals of every decoded agent from `H_enc`, the local states and the
    /// predicted frames' positional encoding `pe_pred` `[T_pred, d]`.
    pub(super) fn propose<T: Float>(
        &self,
        pass: &Pass<'_, T>,
        h_enc: &Var<T>,
        pe_pred: &Var<T>,
    ) -> Proposals<T> {
        let (cfg, p, input, layout) = (pass.cfg, pass.p, pass.input, pass.layout);
        let local = pass.local;
        let (t, d, k, pred) = (input.obs, cfg.d_model, cfg.k, cfg.pred);
        let (m, r) = (input.real_agents(), input.encoded.len());
        let last_state = local
            .reshape(&[r * t, STATE_DIM])
            .index_select(0, &layout.last_rows);
        let e = self.intent.all(p);
        let query = match cfg.decoder_query {
            DecoderQuery::LastState => self.dec_input.forward(p, &last_state),
            DecoderQuery::History => self.dec_input.forward(p, &p.constant(own_histories(input))),
        };
        // What the decoder cross-attends to, per decoded agent [M, Lm, d]: its own encoded
        // history, then (with `neighbours`) one token per nearest neighbour.
        let (memory, memory_pad) = self.decoder_memory(cfg, p, input, h_enc, layout);
        let lm = memory.shape()[1];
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
        Proposals {
            traj: on_trajectory_base(cfg, p, input, traj),
            pooled,
            intentions: e,
        }
    }
}
