//! Elementwise functions.

use crate::element::Float;
use crate::kernels::elementwise::map;
use crate::op::Op;
use crate::var::Var;

impl<T: Float> Var<T> {
    /// `e^x`.
    pub fn exp(&self) -> Var<T> {
        let out = map(self.value(), T::exp);
        self.tape().record(&[self], out.clone(), || Op::Exp { out })
    }

    /// Natural logarithm.
    pub fn log(&self) -> Var<T> {
        let value = map(self.value(), T::ln);
        self.tape().record(&[self], value, || Op::Log {
            x: self.value().clone(),
        })
    }

    /// Square root.
    pub fn sqrt(&self) -> Var<T> {
        let out = map(self.value(), T::sqrt);
        self.tape()
            .record(&[self], out.clone(), || Op::Sqrt { out })
    }

    /// `x^p` for a scalar exponent.
    pub fn powf(&self, p: T) -> Var<T> {
        let value = map(self.value(), |x| x.powf(p));
        self.tape().record(&[self], value, || Op::Powf {
            x: self.value().clone(),
            p,
        })
    }

    /// `x²`.
    pub fn square(&self) -> Var<T> {
        self.mul(self)
    }

    /// `|x|` (gradient 0 at 0).
    pub fn abs(&self) -> Var<T> {
        let value = map(self.value(), T::abs);
        self.tape().record(&[self], value, || Op::Abs {
            x: self.value().clone(),
        })
    }

    /// `max(x, 0)` (gradient 0 at 0).
    pub fn relu(&self) -> Var<T> {
        let value = map(self.value(), |x| if x > T::ZERO { x } else { T::ZERO });
        self.tape().record(&[self], value, || Op::Relu {
            x: self.value().clone(),
        })
    }

    /// GELU, the exact form `x · Φ(x)` with `Φ` the standard normal CDF (PyTorch's default).
    pub fn gelu(&self) -> Var<T> {
        let half = T::from_f64(0.5);
        let inv_sqrt2 = T::from_f64(std::f64::consts::FRAC_1_SQRT_2);
        let value = map(self.value(), |x| {
            half * x * (T::ONE + (x * inv_sqrt2).erf())
        });
        self.tape().record(&[self], value, || Op::Gelu {
            x: self.value().clone(),
        })
    }

    /// Hyperbolic tangent.
    pub fn tanh(&self) -> Var<T> {
        let out = map(self.value(), T::tanh);
        self.tape()
            .record(&[self], out.clone(), || Op::Tanh { out })
    }

    /// Logistic sigmoid `1 / (1 + e^−x)`, computed without overflow.
    pub fn sigmoid(&self) -> Var<T> {
        let out = map(self.value(), |x| {
            if x >= T::ZERO {
                T::ONE / (T::ONE + (-x).exp())
            } else {
                let e = x.exp();
                e / (T::ONE + e)
            }
        });
        self.tape()
            .record(&[self], out.clone(), || Op::Sigmoid { out })
    }
}
