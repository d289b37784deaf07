//! The RankFormer's layers and its forward pass: the encoder (`encoder`), the trajectory
//! decoder (`decoder`) and the path ranker (`ranker`), run in that order on one tape.

use autograd::{Float, Var};
use nn::{
    AttentionBlock, Binding, BlockConfig, Embedding, LayerNorm, Mlp, ParamStore,
    sinusoidal_encoding,
};
use rand::Rng;
use trajdata::scene::STATE_DIM;

use super::layout::BatchLayout;
use super::{ModelOutput, SpatialLayer, SpatialTrace};
use crate::config::{DecoderKind, DecoderQuery, ModelConfig};
use crate::input::ModelInput;
use crate::neighbours::NEIGHBOUR_DIM;
use crate::own_mlp::FRAME_WIDTH;
use head::{Head, PerModeHead};

mod decoder;
mod encoder;
mod head;
mod ranker;

/// What every part of one forward pass reads: the configuration, the bound parameters, the
/// batch and its layout, and the real agents' local states `[R, T, 7]`.
pub(super) struct Pass<'a, T: Float> {
    /// The model's configuration.
    pub cfg: &'a ModelConfig,
    /// The parameters, bound to the pass's tape.
    pub p: &'a Binding<T>,
    /// The batch.
    pub input: &'a ModelInput<T>,
    /// Where each of its tokens sits.
    pub layout: &'a BatchLayout,
    /// `[R, T, 7]` the real agents' local states (a constant of the tape).
    pub local: &'a Var<T>,
}

/// The RankFormer's layers.
#[derive(Clone, Debug)]
pub(super) struct Transformer {
    spatial_encoding: Mlp,
    enc_temporal: Vec<AttentionBlock>,
    enc_spatial: Vec<(AttentionBlock, Mlp)>,
    enc_ln: LayerNorm,
    intent: Embedding,
    dec_input: Mlp,
    decoder: Vec<AttentionBlock>,
    dec_ln: LayerNorm,
    head: Head,
    neighbour: Option<Mlp>,
    rk_spatial: Option<(AttentionBlock, Mlp)>,
    rk_temporal: AttentionBlock,
    rk_modal: AttentionBlock,
    rk_modal_bias: Mlp,
    rk_ln: LayerNorm,
    score: Mlp,
    rk_path: Option<Mlp>,
}

impl Transformer {
    /// Builds the layers, their parameters drawn from `rng` into `store`.
    pub(super) fn new<T: Float, R: Rng + ?Sized>(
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
            dropout: config.dropout,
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
        let head = match (config.decoder, config.mode_heads) {
            (DecoderKind::Steps, _) => Head::Shared(mlp(store, "decoder.head", d, d, 2, rng)),
            (DecoderKind::Modes, false) => Head::Shared(mlp(
                store,
                "decoder.head",
                d,
                config.ffn,
                config.residual_width(),
                rng,
            )),
            (DecoderKind::Modes, true) => Head::PerMode(PerModeHead::new(store, config, rng)),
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

    /// The forward pass (see [`RankFormer::forward_traced`](super::RankFormer::forward_traced)).
    pub(super) fn forward_traced<T: Float>(
        &self,
        cfg: &ModelConfig,
        p: &Binding<T>,
        input: &ModelInput<T>,
        layer: Option<SpatialLayer>,
    ) -> (ModelOutput<T>, Option<SpatialTrace<T>>) {
        let (s, n, t, d, pred) = (input.scenes, input.agents, input.obs, cfg.d_model, cfg.pred);
        let layout = BatchLayout::of(input);
        let pe = sinusoidal_encoding::<T>(t + pred, d, 1);
        let pe_obs = p.constant(pe.reshape(&[t + pred, d])).narrow(0, 0, t);
        let pe_pred = p.constant(pe.clone()).narrow(0, t, pred);
        let local = p
            .constant(input.local.reshape(&[s * n, t, STATE_DIM]))
            .index_select(0, &input.encoded);
        let pass = Pass {
            cfg,
            p,
            input,
            layout: &layout,
            local: &local,
        };
        let encoded = self.encode(&pass, &pe_obs, layer);
        let proposals = self.propose(&pass, &encoded.h_enc, &pe_pred);
        let (log_probs, ranker_trace) = self.rank(&pass, &encoded, &proposals, layer);
        let out = ModelOutput {
            traj: proposals.traj,
            log_probs,
            winner_paths: None,
        };
        (out, encoded.trace.or(ranker_trace))
    }
}
