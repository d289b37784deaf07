//! Where each token of a batch sits: the encoder and the ranker's context run on the `R`
//! real agents' packed rows `[R, T, d]`; spatial attention lays them out on a padded
//! `[S·T, N]` grid (scene and frame, then agent slot); the decoder reads the `M` decoded
//! agents' rows.

use autograd::{Float, Tensor};
use nn::TokenGrid;

use crate::input::ModelInput;

/// The index maps and paddings of one batch, computed once a forward pass.
pub(super) struct BatchLayout {
    /// Packed row of every slot `[S·N]` (`usize::MAX` for a padding slot).
    pub row_of: Vec<usize>,
    /// `[R, T]` temporal key padding: frames where the agent is absent.
    pub t_pad: Tensor<bool>,
    /// `[S·T, N]` spatial key padding: padding slots and absent agents.
    pub s_pad: Tensor<bool>,
    /// The `[S·T, N]` grid over the `R·T` packed tokens.
    pub grid: TokenGrid,
    /// Packed row of each decoded agent `[M]`.
    pub decoded_rows: Vec<usize>,
    /// Token of each decoded agent's last observed frame, in the `[R·T]` rows `[M]`.
    pub last_rows: Vec<usize>,
}

impl BatchLayout {
    /// The layout of `input`.
    pub fn of<T: Float>(input: &ModelInput<T>) -> Self {
        let (s, n, t) = (input.scenes, input.agents, input.obs);
        let r = input.encoded.len();
        let present = |si: usize, a: usize, ti: usize| input.obs_mask[(si * n + a) * t + ti];
        let mut row_of = vec![usize::MAX; s * n];
        for (row, &slot) in input.encoded.iter().enumerate() {
            row_of[slot] = row;
        }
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
        let decoded_rows: Vec<usize> = input.real.iter().map(|&slot| row_of[slot]).collect();
        let last_rows = decoded_rows
            .iter()
            .zip(&input.last_obs)
            .map(|(&row, &lt)| row * t + lt)
            .collect();
        Self {
            row_of,
            t_pad,
            s_pad,
            grid,
            decoded_rows,
            last_rows,
        }
    }
}
