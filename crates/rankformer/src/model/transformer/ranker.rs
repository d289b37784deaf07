//! The path ranker: each agent's context at its last observed frame (spatial and temporal
//! attention over `H_enc`), the pooled decoder features and the intention embeddings, then
//! inter-modal attention with the bias `c_kl = MLP(e_k − e_l)` and a score per mode.

use autograd::{Float, Var};
use nn::BlockArgs;

use super::decoder::Proposals;
use super::encoder::Encoded;
use super::{Pass, Transformer};
use crate::model::{SpatialLayer, SpatialTrace};

impl Transformer {
    /// `[M, K]` log-probabilities of the proposals, and the ranker's spatial layer's trace
    /// when `layer` asks for it.
    ///
    /// With `separate_ranker`, `L_prob` trains the ranker only: what it reads from the
    /// trajectory branch (`H_enc`, `X̄`, `E`) carries no gradient back.
    pub(super) fn rank<T: Float>(
        &self,
        pass: &Pass<'_, T>,
        encoded: &Encoded<T>,
        proposals: &Proposals<T>,
        layer: Option<SpatialLayer>,
    ) -> (Var<T>, Option<SpatialTrace<T>>) {
        let Pass { cfg, p, layout, .. } = *pass;
        let [m, k, d] = [proposals.pooled.shape()[0], cfg.k, cfg.d_model];
        let (r, t, pred) = (encoded.h_enc.shape()[0], encoded.h_enc.shape()[1], cfg.pred);
        let cut = |v: &Var<T>| {
            if cfg.separate_ranker {
                v.detach()
            } else {
                v.clone()
            }
        };
        let (y_rank, e_rank) = (cut(&proposals.pooled), cut(&proposals.intentions));
        let mut c = cut(&encoded.h_enc);
        let mut trace = None;
        if let (Some((block, bias)), Some(ds)) = (&self.rk_spatial, &encoded.ds) {
            let want = layer == Some(SpatialLayer::Ranker);
            let (out, tr) = self.spatial(cfg.heads, p, block, bias, &c, ds, layout, want);
            c = out;
            trace = tr;
        }
        let args = BlockArgs {
            key_padding: Some(&layout.t_pad),
            ..Default::default()
        };
        let c = self.rk_temporal.forward(p, &c, 1, args).out;
        let c_last = c.reshape(&[r * t, d]).index_select(0, &layout.last_rows);
        let mut z = y_rank
            .add(&c_last.reshape(&[m, 1, d]))
            .add(&e_rank.reshape(&[1, k, d]));
        if let Some(path) = &self.rk_path {
            // Each mode's proposed path itself (detached: ranking does not move it).
            let paths = proposals.traj.detach().reshape(&[m, k, pred * 2]);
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
        (logits.log_softmax(-1), trace)
    }
}
