//! Broadcasting arithmetic and scalar ops.

use std::ops::{Add, Div, Mul, Neg, Sub};

use crate::element::Float;
use crate::kernels::elementwise::{map, zip_broadcast};
use crate::op::Op;
use crate::var::Var;

impl<T: Float> Var<T> {
    /// `self + other` with NumPy broadcasting.
    ///
    /// # Panics
    /// If the shapes do not broadcast (the message names both shapes).
    #[track_caller]
    pub fn add(&self, other: &Var<T>) -> Var<T> {
        let value = zip_broadcast("add", self.value(), other.value(), |a, b| a + b);
        self.tape().record(&[self, other], value, || Op::Add {
            a_shape: self.shape().to_vec(),
            b_shape: other.shape().to_vec(),
        })
    }

    /// `self − other` with NumPy broadcasting.
    ///
    /// # Panics
    /// If the shapes do not broadcast.
    #[track_caller]
    pub fn sub(&self, other: &Var<T>) -> Var<T> {
        let value = zip_broadcast("sub", self.value(), other.value(), |a, b| a - b);
        self.tape().record(&[self, other], value, || Op::Sub {
            a_shape: self.shape().to_vec(),
            b_shape: other.shape().to_vec(),
        })
    }

    /// `self ⊙ other` (elementwise) with NumPy broadcasting.
    ///
    /// # Panics
    /// If the shapes do not broadcast.
    #[track_caller]
    pub fn mul(&self, other: &Var<T>) -> Var<T> {
        let value = zip_broadcast("mul", self.value(), other.value(), |a, b| a * b);
        self.tape().record(&[self, other], value, || Op::Mul {
            a: self.value().clone(),
            b: other.value().clone(),
        })
    }

    /// `self / other` (elementwise) with NumPy broadcasting.
    ///
    /// # Panics
    /// If the shapes do not broadcast.
    #[track_caller]
    pub fn div(&self, other: &Var<T>) -> Var<T> {
        let value = zip_broadcast("div", self.value(), other.value(), |a, b| a / b);
        self.tape().record(&[self, other], value, || Op::Div {
            a: self.value().clone(),
            b: other.value().clone(),
        })
    }

    /// `−self`.
    pub fn neg(&self) -> Var<T> {
        let value = map(self.value(), |a| -a);
        self.tape().record(&[self], value, || Op::Neg)
    }

    /// `self + s` for a scalar `s`.
    pub fn add_scalar(&self, s: T) -> Var<T> {
        let value = map(self.value(), |a| a + s);
        self.tape().record(&[self], value, || Op::AddScalar)
    }

    /// `self − s` for a scalar `s`.
    pub fn sub_scalar(&self, s: T) -> Var<T> {
        self.add_scalar(-s)
    }

    /// `self · s` for a scalar `s`.
    pub fn mul_scalar(&self, s: T) -> Var<T> {
        let value = map(self.value(), |a| a * s);
        self.tape().record(&[self], value, || Op::MulScalar(s))
    }

    /// `self / s` for a scalar `s`.
    pub fn div_scalar(&self, s: T) -> Var<T> {
        self.mul_scalar(T::ONE / s)
    }
}

macro_rules! binary_operator {
    ($trait:ident, $method:ident) => {
        impl<T: Float> $trait<&Var<T>> for &Var<T> {
            type Output = Var<T>;
            #[track_caller]
            fn $method(self, rhs: &Var<T>) -> Var<T> {
                Var::$method(self, rhs)
            }
        }
        impl<T: Float> $trait<Var<T>> for Var<T> {
            type Output = Var<T>;
            #[track_caller]
            fn $method(self, rhs: Var<T>) -> Var<T> {
                Var::$method(&self, &rhs)
            }
        }
    };
}

binary_operator!(Add, add);
binary_operator!(Sub, sub);
binary_operator!(Mul, mul);
binary_operator!(Div, div);

impl<T: Float> Neg for &Var<T> {
    type Output = Var<T>;
    fn neg(self) -> Var<T> {
        Var::neg(self)
    }
}
