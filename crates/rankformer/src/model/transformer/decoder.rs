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
use crate::model::residual_basis::residual_paths;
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
        // The decoded agents `m0..m0 + c`: their modes' features and paths. Agents do not
        // see each other in the decoder, so any split of them gives the same rows.
        let decode_agents = |m0: usize, c: usize| -> (Var<T>, Var<T>) {
            let query = if c == m {
                query.clone()
            } else {
                query.narrow(0, m0, c)
            };
            match cfg.decoder {
                DecoderKind::Steps => {
                    let y = query
                        .reshape(&[c, 1, 1, d])
                        .add(&e.reshape(&[1, k, 1, d]))
                        .add(&pe_pred.reshape(&[1, 1, pred, d]));
                    let repeated: Vec<usize> = (m0..m0 + c)
                        .flat_map(|mi| std::iter::repeat_n(mi, k))
                        .collect();
                    let memory = memory.index_select(0, &repeated);
                    let memory_pad = Tensor::from_fn(&[c * k, lm], |i| {
                        memory_pad.data()[repeated[i / lm] * lm + i % lm]
                    });
                    let y = self.decode(p, y, 2, &memory, &memory_pad);
                    let traj = self.head.forward(p, &y).cumsum(2);
                    (y.mean(&[2], false), traj)
                }
                DecoderKind::Modes => {
                    let (memory, memory_pad) = if c == m {
                        (memory.clone(), memory_pad.clone())
                    } else {
                        let pad = &memory_pad.data()[m0 * lm..(m0 + c) * lm];
                        (
                            memory.narrow(0, m0, c),
                            Tensor::from_vec(pad.to_vec(), &[c, lm]),
                        )
                    };
                    let y = query.reshape(&[c, 1, d]).add(&e.reshape(&[1, k, d]));
                    let y = self.decode(p, y, 1, &memory, &memory_pad);
                    let traj = residual_paths(cfg, p, &self.head.forward(p, &y), c);
                    (y, traj)
                }
            }
        };
        // Without a tape, the agents go through in chunks whose tokens stay in the core's
        // cache between the decoder's ops; with one, all at once (one graph to differentiate).
        let chunk = if p.tape().is_recording() {
            m.max(1)
        } else {
            inference_chunk(cfg)
        };
        let spans = agent_chunks(m, chunk);
        let (pooled, mut traj) = if spans.len() == 1 {
            decode_agents(0, m)
        } else {
            let parts: Vec<(Var<T>, Var<T>)> =
                spans.iter().map(|&(m0, c)| decode_agents(m0, c)).collect();
            let pooled: Vec<&Var<T>> = parts.iter().map(|(f, _)| f).collect();
            let traj: Vec<&Var<T>> = parts.iter().map(|(_, t)| t).collect();
            (Var::concat(&pooled, 0), Var::concat(&traj, 0))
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

/// The decoded agents of one inference chunk: the fewest whose decoder tokens (`K` or
/// `K·T_pred` an agent) reach [`INFERENCE_CHUNK_TOKENS`], a whole multiple of the agents that
/// fill 128-row blocks (the row blocks of `autograd`'s linear kernel).
fn inference_chunk(cfg: &ModelConfig) -> usize {
    let per_agent = match cfg.decoder {
        DecoderKind::Steps => cfg.k * cfg.pred,
        DecoderKind::Modes => cfg.k,
    }
    .max(1);
    let unit = 128 / gcd(128, per_agent);
    INFERENCE_CHUNK_TOKENS.div_ceil(per_agent).div_ceil(unit) * unit
}

/// `(first agent, agents)` of each chunk of `m` agents, `chunk` agents a chunk, the last one
/// holding the rest. A rest of one agent joins the chunk before it: a product of one row takes
/// another path in faer (a matrix-vector product, other rounding), and the per-mode heads
/// multiply each mode's rows of the chunk alone. The chunks start where the whole batch's
/// 128-row blocks do, so every other product sees the blocks of the whole batch.
fn agent_chunks(m: usize, chunk: usize) -> Vec<(usize, usize)> {
    let mut spans: Vec<(usize, usize)> = (0..m)
        .step_by(chunk.max(1))
        .map(|m0| (m0, chunk.min(m - m0)))
        .collect();
    if spans.len() > 1 && spans.last().is_some_and(|&(_, c)| c == 1) {
        spans.pop();
        spans.last_mut().expect("two spans").1 += 1;
    }
    if spans.is_empty() {
        spans.push((0, m));
    }
    spans
}

/// About 1000 tokens of width 64 (256 KiB), with the feed-forward network's 256-wide
/// hidden rows (1 MiB), for a chunk that stays near the core's level-2 cache.
const INFERENCE_CHUNK_TOKENS: usize = 1024;

fn gcd(a: usize, b: usize) -> usize {
    if b == 0 { a } else { gcd(b, a % b) }
}

#[cfg(test)]
mod tests {
    use autograd::Tape;
    use nn::{Mode, ParamStore};
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    use super::inference_chunk;
    use crate::bench::{bench_batch, simulator_windows};
    use crate::config::{DecoderKind, ModelConfig};
    use crate::input::{Decode, ModelInput};
    use crate::model::RankFormer;

    /// Inference decodes the agents a chunk at a time; a recording tape decodes them all at
    /// once. Both give the same bits, for both decoder kinds and per-mode heads.
    #[test]
    fn chunked_inference_gives_the_bits_of_the_whole_batch() {
        let (windows, paper, scene) = simulator_windows();
        let b = bench_batch(&windows, 12, &scene);
        let small = ModelConfig {
            d_model: 16,
            ffn: 32,
            ..paper
        };
        let configs = [
            small.clone(),
            ModelConfig {
                decoder: DecoderKind::Modes,
                k: 20,
                mode_heads: true,
                neighbours: 4,
                speed_residuals: true,
                ..small.clone()
            },
        ];
        for config in configs {
            let input = ModelInput::for_model(&b, Decode::All, &config);
            let decoded = input.real_agents();
            assert!(
                decoded > inference_chunk(&config),
                "{decoded} agents fit one chunk of {}",
                inference_chunk(&config)
            );
            let mut store = ParamStore::<f32>::new();
            let model = RankFormer::new(&mut store, &config, &mut ChaCha8Rng::seed_from_u64(3));
            let run = |tape: Tape<f32>| {
                let p = store.bind(&tape, Mode::Eval);
                let out = model.forward(&p, &input);
                (out.traj.value().clone(), out.log_probs.value().clone())
            };
            let (whole, chunked) = (run(Tape::new()), run(Tape::no_grad()));
            assert_eq!(whole.0.shape(), chunked.0.shape());
            let bits = |t: &autograd::Tensor<f32>| -> Vec<u32> {
                t.data().iter().map(|v| v.to_bits()).collect()
            };
            assert_eq!(
                bits(&whole.0),
                bits(&chunked.0),
                "paths, {:?}",
                config.decoder
            );
            assert_eq!(bits(&whole.1), bits(&chunked.1), "log-probabilities");
        }
    }

    #[test]
    fn no_chunk_holds_a_single_agent_unless_the_batch_does() {
        use super::agent_chunks;
        assert_eq!(agent_chunks(0, 16), [(0, 0)]);
        assert_eq!(agent_chunks(1, 16), [(0, 1)]);
        assert_eq!(agent_chunks(16, 16), [(0, 16)]);
        assert_eq!(agent_chunks(17, 16), [(0, 17)]);
        assert_eq!(agent_chunks(18, 16), [(0, 16), (16, 2)]);
        assert_eq!(agent_chunks(33, 16), [(0, 16), (16, 17)]);
        for m in 0..100 {
            let spans = agent_chunks(m, 16);
            assert_eq!(spans.iter().map(|s| s.1).sum::<usize>(), m);
            assert!(spans.windows(2).all(|w| w[0].0 + w[0].1 == w[1].0));
            assert!(m <= 1 || spans.iter().all(|s| s.1 >= 2), "{m}: {spans:?}");
        }
    }

    #[test]
    fn chunks_fill_whole_row_blocks() {
        for (k, pred, decoder) in [
            (6, 12, DecoderKind::Steps),
            (20, 12, DecoderKind::Modes),
            (6, 12, DecoderKind::Modes),
            (5, 10, DecoderKind::Steps),
        ] {
            let config = ModelConfig {
                k,
                pred,
                decoder,
                ..ModelConfig::default()
            };
            let c = inference_chunk(&config);
            let per_agent = if decoder == DecoderKind::Steps {
                k * pred
            } else {
                k
            };
            assert_eq!(c * per_agent % 128, 0, "{c} agents of {per_agent} rows");
            assert!(c * per_agent >= 1024 && c * per_agent < 1024 + 128 * per_agent);
        }
    }
}
