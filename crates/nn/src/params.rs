//! Named parameters and their binding to one step's tape.

use std::cell::RefCell;
use std::collections::HashMap;

use autograd::{Float, Gradients, Tape, Tensor, Var};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// Handle of a parameter inside its [`ParamStore`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct ParamId(usize);

impl ParamId {
    /// Position of the parameter in its store (the order of [`ParamStore::iter`]).
    pub fn index(self) -> usize {
        self.0
    }
}

/// One named parameter.
#[derive(Clone, Debug)]
pub struct Param<T> {
    /// Dotted path, e.g. `encoder.layers.0.temporal.attn.q.weight`.
    pub name: String,
    /// Current value.
    pub value: Tensor<T>,
    /// Whether AdamW applies weight decay (false for LayerNorm gains and all biases).
    pub decay: bool,
}

/// Every parameter of a model, in creation order, addressed by [`ParamId`] or by name.
#[derive(Clone, Debug, Default)]
pub struct ParamStore<T> {
    params: Vec<Param<T>>,
    by_name: HashMap<String, usize>,
}

impl<T: Float> ParamStore<T> {
    /// An empty store.
    pub fn new() -> Self {
        Self {
            params: Vec::new(),
            by_name: HashMap::new(),
        }
    }

    /// Adds a parameter.
    ///
    /// # Panics
    /// If the name is already taken (two layers built with the same path).
    #[track_caller]
    pub fn add(&mut self, name: impl Into<String>, value: Tensor<T>, decay: bool) -> ParamId {
        let name = name.into();
        assert!(
            !self.by_name.contains_key(&name),
            "ParamStore::add: parameter name `{name}` is already used"
        );
        self.by_name.insert(name.clone(), self.params.len());
        self.params.push(Param { name, value, decay });
        ParamId(self.params.len() - 1)
    }

    /// The value of a parameter.
    pub fn get(&self, id: ParamId) -> &Tensor<T> {
        &self.params[id.0].value
    }

    /// Mutable access to a parameter's value.
    pub fn get_mut(&mut self, id: ParamId) -> &mut Tensor<T> {
        &mut self.params[id.0].value
    }

    /// The id of a named parameter.
    pub fn id(&self, name: &str) -> Option<ParamId> {
        self.by_name.get(name).map(|&i| ParamId(i))
    }

    /// All parameters in creation order.
    pub fn iter(&self) -> impl Iterator<Item = &Param<T>> {
        self.params.iter()
    }

    /// All parameters, mutably, in creation order.
    pub fn iter_mut(&mut self) -> impl Iterator<Item = &mut Param<T>> {
        self.params.iter_mut()
    }

    /// Number of parameter tensors.
    pub fn len(&self) -> usize {
        self.params.len()
    }

    /// Whether the store is empty.
    pub fn is_empty(&self) -> bool {
        self.params.is_empty()
    }

    /// Total number of scalar parameters.
    pub fn num_elements(&self) -> usize {
        self.params.iter().map(|p| p.value.numel()).sum()
    }

    /// Every value, in order (what [`Binding::from_vars`] and gradient checks take).
    pub fn values(&self) -> Vec<Tensor<T>> {
        self.params.iter().map(|p| p.value.clone()).collect()
    }

    /// Puts every parameter on `tape` as a leaf, for one forward (and backward) pass.
    pub fn bind(&self, tape: &Tape<T>, mode: Mode) -> Binding<T> {
        let vars = self
            .params
            .iter()
            .map(|p| tape.leaf(p.value.clone()))
            .collect();
        Binding::from_vars(tape, vars, mode)
    }
}

/// Training or inference, and the seed of dropout masks in training.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    /// Dropout active, masks drawn from a generator seeded with this value.
    Train {
        /// Dropout seed for this pass.
        seed: u64,
    },
    /// Dropout off.
    Eval,
}

/// The parameters of one pass as vars on its tape, plus the pass's mode.
pub struct Binding<T: Float> {
    tape: Tape<T>,
    vars: Vec<Var<T>>,
    mode: Mode,
    rng: RefCell<ChaCha8Rng>,
}

impl<T: Float> Binding<T> {
    /// Binds given vars as the parameters (in store order). Gradient checks use this to
    /// differentiate with respect to parameters they perturb themselves.
    pub fn from_vars(tape: &Tape<T>, vars: Vec<Var<T>>, mode: Mode) -> Self {
        let seed = match mode {
            Mode::Train { seed } => seed,
            Mode::Eval => 0,
        };
        Self {
            tape: tape.clone(),
            vars,
            mode,
            rng: RefCell::new(ChaCha8Rng::seed_from_u64(seed)),
        }
    }

    /// The var of a parameter.
    ///
    /// # Panics
    /// If the binding holds fewer parameters than the id implies (a layer from another store).
    #[track_caller]
    pub fn var(&self, id: ParamId) -> &Var<T> {
        let n = self.vars.len();
        self.vars
            .get(id.0)
            .unwrap_or_else(|| panic!("Binding::var: parameter {} of a binding with {n}", id.0))
    }

    /// The tape of this pass.
    pub fn tape(&self) -> &Tape<T> {
        &self.tape
    }

    /// The pass's mode.
    pub fn mode(&self) -> Mode {
        self.mode
    }

    /// Whether dropout is active.
    pub fn training(&self) -> bool {
        matches!(self.mode, Mode::Train { .. })
    }

    /// The pass's random generator (dropout masks).
    pub fn rng(&self) -> std::cell::RefMut<'_, ChaCha8Rng> {
        self.rng.borrow_mut()
    }

    /// A constant on this pass's tape.
    pub fn constant(&self, value: Tensor<T>) -> Var<T> {
        self.tape.constant(value)
    }

    /// Every parameter's gradient in store order (zeros where the loss does not reach it).
    pub fn gradients(&self, grads: &Gradients<T>) -> Vec<Tensor<T>> {
        self.vars.iter().map(|v| grads.get_or_zeros(v)).collect()
    }
}
