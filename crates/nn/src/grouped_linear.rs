//! A fully connected layer with its own weights for each group of an axis: `y[.., g, :] =
//! x[.., g, :] W_gᵀ + b_g` (the decoder's per-mode output slots).

use autograd::{Float, Tensor, Var};
use rand::Rng;

use crate::init::Init;
use crate::params::{Binding, ParamId, ParamStore};

/// `groups` linear maps `inputs → outputs`, applied to the second-to-last axis's groups:
/// weight `[groups, outputs, inputs]`, bias `[groups, outputs]`.
#[derive(Clone, Debug)]
pub struct GroupedLinear {
    weight: ParamId,
    bias: ParamId,
    groups: usize,
    inputs: usize,
    outputs: usize,
}

impl GroupedLinear {
    /// Creates `{name}.weight` (each group's `[outputs, inputs]` block drawn by `init` as a
    /// layer of its own) and `{name}.bias` (zeros).
    pub fn new<T: Float, R: Rng + ?Sized>(
        store: &mut ParamStore<T>,
        name: &str,
        groups: usize,
        inputs: usize,
        outputs: usize,
        init: Init,
        rng: &mut R,
    ) -> Self {
        let mut w = Vec::with_capacity(groups * outputs * inputs);
        for _ in 0..groups {
            w.extend_from_slice(init.sample::<T, R>(&[outputs, inputs], rng).data());
        }
        let weight = store.add(
            format!("{name}.weight"),
            Tensor::from_vec(w, &[groups, outputs, inputs]),
            true,
        );
        let bias = store.add(
            format!("{name}.bias"),
            Tensor::zeros(&[groups, outputs]),
            false,
        );
        Self {
            weight,
            bias,
            groups,
            inputs,
            outputs,
        }
    }

    /// Applies each group's map to `x` `[.., groups, inputs]`, giving `[.., groups,
    /// outputs]`.
    ///
    /// # Panics
    /// If `x` does not end in `[groups, inputs]`; the message names the shapes.
    #[track_caller]
    pub fn forward<T: Float>(&self, p: &Binding<T>, x: &Var<T>) -> Var<T> {
        let shape = x.shape().to_vec();
        let (g, i, o) = (self.groups, self.inputs, self.outputs);
        assert!(
            shape.len() >= 2 && shape[shape.len() - 2..] == [g, i],
            "GroupedLinear: input {shape:?} does not end in [{g}, {i}]"
        );
        let rows = x.value().numel() / (g * i).max(1);
        let by_group = x.reshape(&[rows, g, i]).permute(&[1, 0, 2]);
        let y = by_group
            .matmul_t(p.var(self.weight), false, true)
            .permute(&[1, 0, 2])
            .add(p.var(self.bias));
        let mut out_shape = shape;
        *out_shape.last_mut().expect("rank >= 2") = o;
        y.reshape(&out_shape)
    }
}

#[cfg(test)]
mod tests {
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    use super::*;
    use crate::params::Mode;

    #[test]
    fn each_group_has_its_own_map() {
        let mut store = ParamStore::<f64>::new();
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let layer = GroupedLinear::new(&mut store, "g", 3, 2, 4, Init::KaimingUniform, &mut rng);
        let tape = autograd::Tape::new();
        let p = store.bind(&tape, Mode::Eval);
        let x = Tensor::from_fn(&[5, 3, 2], |f| (f as f64 * 0.37).sin());
        let y = layer.forward(&p, &tape.constant(x.clone()));
        assert_eq!(y.shape(), &[5, 3, 4]);
        let (w, b) = (
            p.var(layer.weight).value().clone(),
            p.var(layer.bias).value().clone(),
        );
        for r in 0..5 {
            for g in 0..3 {
                for j in 0..4 {
                    let want = b.at(&[g, j])
                        + (0..2)
                            .map(|k| x.at(&[r, g, k]) * w.at(&[g, j, k]))
                            .sum::<f64>();
                    assert!((y.value().at(&[r, g, j]) - want).abs() < 1e-12);
                }
            }
        }
    }
}
