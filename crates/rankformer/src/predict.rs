//! Running a trained model over windows: per-target predictions and the metrics of a split.

use autograd::{Tape, Tensor};
use nn::{Mode, ParamStore};
use trajdata::batch::{Batch, batch};
use trajdata::metrics::{AgentPrediction, Metrics, MetricsAccumulator};
use trajdata::scene::{SceneConfig, Transform, scene_transformed};
use trajdata::window::Window;

use crate::input::{Decode, ModelInput};
use crate::mirror_average;
use crate::model::RankFormer;
use crate::train::shard_pools::ShardPools;

/// The predictions for one window's decoded agents, in the agents' local frames.
#[derive(Clone, Debug, Default)]
pub struct WindowPrediction {
    /// Per decoded agent: K trajectories and mode probabilities.
    pub agents: Vec<AgentPrediction>,
    /// Per decoded agent: its true future (zeros where absent).
    pub truths: Vec<Vec<[f64; 2]>>,
    /// Per decoded agent: whether it is a target.
    pub target: Vec<bool>,
    /// Per decoded agent: its id in the source file.
    pub ids: Vec<i64>,
    /// Per decoded agent: the origin of its local frame (world coordinates).
    pub origins: Vec<[f64; 2]>,
}

/// The index of the most probable mode (the first of equals): what top-1 metrics score.
pub fn most_probable(probs: &[f64]) -> usize {
    (0..probs.len())
        .max_by(|&i, &j| probs[i].total_cmp(&probs[j]).then(j.cmp(&i)))
        .unwrap_or(0)
}

impl WindowPrediction {
    /// Decoded agent `a`'s `K` trajectories in world coordinates (its local paths moved to
    /// the origin of its frame).
    pub fn world_modes(&self, a: usize) -> Vec<Vec<[f64; 2]>> {
        let o = self.origins[a];
        self.agents[a]
            .modes
            .iter()
            .map(|m| m.iter().map(|q| [q[0] + o[0], q[1] + o[1]]).collect())
            .collect()
    }
}

/// Splits a batch's outputs (`traj` `[M, K, T_pred, 2]`, `log_probs` `[M, K]`) into one
/// [`WindowPrediction`] per scene, trajectories turned back from each agent's frame to the
/// translated local frame.
pub fn unpack(
    b: &Batch,
    x: &ModelInput<f32>,
    traj: &Tensor<f32>,
    log_probs: &Tensor<f32>,
) -> Vec<WindowPrediction> {
    let (k, pred) = (log_probs.shape()[1], traj.shape()[2]);
    let (tr, lp, fut) = (traj.data(), log_probs.data(), x.future.data());
    let mut per_scene = vec![WindowPrediction::default(); b.scenes];
    for (m, &slot) in x.real.iter().enumerate() {
        let (si, a) = (slot / b.agents, slot % b.agents);
        let (sin, cos) = x.frame_angle[slot].sin_cos();
        let back = |p: [f64; 2]| [cos * p[0] - sin * p[1], sin * p[0] + cos * p[1]];
        let point = |o: usize| back([tr[o] as f64, tr[o + 1] as f64]);
        let modes = (0..k)
            .map(|kk| {
                (0..pred)
                    .map(|t| point(((m * k + kk) * pred + t) * 2))
                    .collect()
            })
            .collect();
        let probs = (0..k).map(|kk| (lp[m * k + kk] as f64).exp()).collect();
        let truth = (0..pred)
            .map(|t| {
                let o = (m * pred + t) * 2;
                back([fut[o] as f64, fut[o + 1] as f64])
            })
            .collect();
        let w = &mut per_scene[si];
        w.agents.push(AgentPrediction { modes, probs });
        w.truths.push(truth);
        w.target.push(x.target[m]);
        w.ids.push(b.meta[si].2[a]);
        w.origins.push(b.origin[slot]);
    }
    per_scene
}

/// Predicts every window, `batch_scenes` windows per forward pass, without rotation and
/// without an agent cap (so every agent the window has is context). With
/// `model.mirror_average`, each window is also predicted reflected and the two are averaged
/// ([`crate::mirror_average`]).
pub fn predict_windows(
    model: &RankFormer,
    store: &ParamStore<f32>,
    windows: &[Window],
    scene_config: &SceneConfig,
    batch_scenes: usize,
    decode: Decode,
) -> Vec<WindowPrediction> {
    let mut pools = ShardPools::default();
    predict_windows_on(
        &mut pools,
        model,
        store,
        windows,
        scene_config,
        batch_scenes,
        decode,
    )
}

/// [`predict_windows`] on the caller's worker pools (a trainer's validation runs on the
/// threads, and so reuses the memory, of its training shards: the same numbers).
fn predict_windows_on(
    pools: &mut ShardPools,
    model: &RankFormer,
    store: &ParamStore<f32>,
    windows: &[Window],
    scene_config: &SceneConfig,
    batch_scenes: usize,
    decode: Decode,
) -> Vec<WindowPrediction> {
    let run = Forward {
        model,
        store,
        windows,
        scene_config,
        batch_scenes,
        decode,
    };
    run.predict(pools)
}

/// What one prediction over a list of windows reads.
struct Forward<'a> {
    model: &'a RankFormer,
    store: &'a ParamStore<f32>,
    windows: &'a [Window],
    scene_config: &'a SceneConfig,
    batch_scenes: usize,
    decode: Decode,
}

impl Forward<'_> {
    /// [`predict_windows`] on `pools`.
    fn predict(&self, pools: &mut ShardPools) -> Vec<WindowPrediction> {
        let direct = self.pass(pools, false);
        if !self.model.config().mirror_average {
            return direct;
        }
        let reflected = self.pass(pools, true);
        direct
            .into_iter()
            .zip(reflected)
            .map(|(d, r)| mirror_average::average_window(d, &mirror_average::reflect_back(r)))
            .collect()
    }

    /// One forward pass over every window, each reflected (`y → −y` about its reference)
    /// first when `mirror`. The batches of `batch_scenes` windows run on `pools`, one worker
    /// per thread each on a one-thread pool of its own (a batch's kernels run sequentially,
    /// and give the bits they give on any number of threads), each batch on its own tape,
    /// and come back in window order, so the result is the same on any number of threads.
    fn pass(&self, pools: &mut ShardPools, mirror: bool) -> Vec<WindowPrediction> {
        let Self {
            model,
            store,
            windows,
            scene_config,
            batch_scenes,
            decode,
        } = *self;
        let chunks: Vec<&[Window]> = windows.chunks(batch_scenes.max(1)).collect();
        // A padded batch's work: its windows times its largest window's agents.
        let costs: Vec<u64> = chunks
            .iter()
            .map(|c| (c.len() * c.iter().map(|w| w.agents.len()).max().unwrap_or(0)) as u64)
            .collect();
        let per_batch = pools.map(&chunks, &costs, |_, chunk| {
            let scenes: Vec<_> = chunk
                .iter()
                .map(|w| scene_transformed(w, scene_config, &Transform::mirror(mirror)))
                .collect();
            let refs: Vec<_> = scenes.iter().collect();
            let b = batch(&refs, None);
            let x = ModelInput::<f32>::for_model(&b, decode, model.config());
            if x.real_agents() > 0 {
                let tape = Tape::no_grad();
                let p = store.bind(&tape, Mode::Eval);
                let y = model.forward(&p, &x);
                unpack(&b, &x, y.traj.value(), y.log_probs.value())
            } else {
                vec![WindowPrediction::default(); chunk.len()]
            }
        });
        per_batch.into_iter().flatten().collect()
    }
}

/// Top-1 and min-over-K ADE/FDE (per agent and joint) over the windows' target agents.
pub fn evaluate(
    model: &RankFormer,
    store: &ParamStore<f32>,
    windows: &[Window],
    scene_config: &SceneConfig,
    batch_scenes: usize,
) -> Metrics {
    accumulate(model, store, windows, scene_config, batch_scenes).finish()
}

/// The metric sums of [`evaluate`] before averaging (shards of a split add up).
pub fn accumulate(
    model: &RankFormer,
    store: &ParamStore<f32>,
    windows: &[Window],
    scene_config: &SceneConfig,
    batch_scenes: usize,
) -> MetricsAccumulator {
    let mut pools = ShardPools::default();
    accumulate_on(
        &mut pools,
        model,
        store,
        windows,
        scene_config,
        batch_scenes,
    )
}

/// [`accumulate`] on the caller's worker pools ([`predict_windows_on`]).
pub(crate) fn accumulate_on(
    pools: &mut ShardPools,
    model: &RankFormer,
    store: &ParamStore<f32>,
    windows: &[Window],
    scene_config: &SceneConfig,
    batch_scenes: usize,
) -> MetricsAccumulator {
    let mut acc = MetricsAccumulator::new();
    let predictions = predict_windows_on(
        pools,
        model,
        store,
        windows,
        scene_config,
        batch_scenes,
        Decode::Targets,
    );
    for w in predictions {
        acc.add_window(&w.agents, &w.truths);
    }
    acc
}
