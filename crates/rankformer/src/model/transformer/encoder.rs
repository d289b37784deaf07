//! The encoder: temporal attention along each agent's observed frames, then spatial
//! attention across the agents of each scene and frame with the per-head bias
//! `b_ij = MLP(Δs_ij)`, `enc_layers` times.

use autograd::{Float, Var};
use nn::{AttentionBlock, Binding, BlockArgs, Mlp};

use super::{Pass, Transformer};
use crate::model::layout::BatchLayout;
use crate::model::relative::{RelativeStates, relative_states};
use crate::model::{SpatialLayer, SpatialTrace};

/// What the encoder hands on.
pub(super) struct Encoded<T: Float> {
    /// `H_enc` `[R, T, d]`: every real agent's encoded frames.
    pub h_enc: Var<T>,
    /// `Δs_ij` of the batch, when the model has spatial attention (the ranker reads it too).
    pub ds: Option<RelativeStates<T>>,
    /// The traced encoder spatial layer, if one was asked for.
    pub trace: Option<SpatialTrace<T>>,
}

impl Transformer {
    /// Spatial attention over agents with the per-head bias `b_ij = MLP(s_i − s_j)`, on the
    /// packed tokens `h` `[R, T, d]` laid out on the `[S·T, N]` grid (absent agents and
    /// frames masked as keys).
    #[allow(clippy::too_many_arguments)]
    pub(super) fn spatial<T: Float>(
        &self,
        heads: usize,
        p: &Binding<T>,
        block: &AttentionBlock,
        bias_mlp: &Mlp,
        h: &Var<T>,
        pairs: &RelativeStates<T>,
        layout: &BatchLayout,
        trace: bool,
    ) -> (Var<T>, Option<SpatialTrace<T>>) {
        let [r, t, d] = [h.shape()[0], h.shape()[1], h.shape()[2]];
        let (grid, padding) = (&layout.grid, &layout.s_pad);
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

    /// `H_enc` from the agents' local states plus the observed frames'
    /// positional encoding `pe_obs` `[T, d]`.
    pub(super) fn encode<T: Float>(
        &self,
        pass: &Pass<'_, T>,
        pe_obs: &Var<T>,
        layer: Option<SpatialLayer>,
    ) -> Encoded<T> {
        let (cfg, p, input, layout) = (pass.cfg, pass.p, pass.input, pass.layout);
        let local = pass.local;
        let mut trace = None;
        let mut h = self.spatial_encoding.forward(p, local).add(pe_obs);
        let ds = cfg
            .spatial
            .then(|| relative_states(p, input, cfg.agent_frame.rotates()));
        for l in 0..cfg.enc_layers {
            let args = BlockArgs {
                key_padding: Some(&layout.t_pad),
                ..Default::default()
            };
            h = self.enc_temporal[l].forward(p, &h, 1, args).out;
            if let (Some((block, bias)), Some(ds)) = (self.enc_spatial.get(l), &ds) {
                let want = layer == Some(SpatialLayer::Encoder(l));
                let (out, tr) = self.spatial(cfg.heads, p, block, bias, &h, ds, layout, want);
                h = out;
                trace = trace.or(tr);
            }
        }
        Encoded {
            h_enc: self.enc_ln.forward(p, &h),
            ds,
            trace,
        }
    }
}
