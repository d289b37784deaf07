//! Training targets whose future is cut short: agents seen in every observed frame of a
//! window who leave the recording before its last frame.
//!
//! The protocol scores only agents present in all of a window's frames, so an agent whose
//! track is shorter than a window is never a target, however many frames of future it has.
//! Those are often the fast walkers, who cross the view quickly: in the zara1 split's
//! training files, tracks of 9–19 frames walk at 1.78 m/s on average and tracks of 20 frames
//! or more at 0.90 m/s. Promoting them to training targets, their loss over the future frames
//! they have, lets the model learn from them. Validation and test windows never get partial
//! targets: every figure is still the protocol's.

use crate::window::Window;

/// Marks as targets the agents of `windows` that are present in every one of the first `obs`
/// frames and in at least `min_future` frames after them, those frames one unbroken run from
/// the first future frame (the frames after the run absent). Agents that are targets
/// already stay; the others stay context. Returns how many agents were promoted.
///
/// # Panics
/// If `min_future` is 0 (every observed agent would qualify, with no future to learn from).
#[track_caller]
pub fn promote_partial_targets<'a>(
    windows: impl IntoIterator<Item = &'a mut Window>,
    obs: usize,
    min_future: usize,
) -> usize {
    assert!(
        min_future > 0,
        "promote_partial_targets: a partial target needs at least one future frame"
    );
    let mut promoted = 0;
    for w in windows {
        for a in w.agents.iter_mut().filter(|a| !a.target) {
            let (seen, future) = a.positions.split_at(obs.min(a.positions.len()));
            let run = future.iter().take_while(|p| p.is_some()).count();
            let rest_absent = future[run..].iter().all(Option::is_none);
            if seen.len() == obs
                && seen.iter().all(Option::is_some)
                && run >= min_future
                && rest_absent
            {
                a.target = true;
                promoted += 1;
            }
        }
    }
    promoted
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::window::WindowAgent;

    fn agent(id: i64, present: &[bool]) -> WindowAgent {
        WindowAgent {
            id,
            positions: present
                .iter()
                .map(|&p| p.then_some([id as f64, 0.0]))
                .collect(),
            target: present.iter().all(|&p| p),
        }
    }

    #[test]
    fn agents_who_leave_after_enough_future_frames_become_targets() {
        let (y, n) = (true, false);
        let mut w = vec![Window {
            file: "f.txt".into(),
            frames: (0..6).collect(),
            agents: vec![
                agent(1, &[y, y, y, y, y, y]), // a full target already
                agent(2, &[y, y, y, y, n, n]), // observed, two future frames: promoted
                agent(3, &[y, y, y, n, n, n]), // one future frame: too few
                agent(4, &[n, y, y, y, y, n]), // missed an observed frame
                agent(5, &[y, y, y, n, y, y]), // a gap in the future: not one run
                agent(6, &[y, y, y, y, y, n]), // three future frames: promoted
            ],
        }];
        assert_eq!(promote_partial_targets(&mut w, 2, 2), 2);
        let targets: Vec<i64> = w[0].targets().map(|a| a.id).collect();
        assert_eq!(targets, vec![1, 2, 6]);
        // Idempotent: promoted agents are targets now.
        assert_eq!(promote_partial_targets(&mut w, 2, 2), 0);
    }

    #[test]
    #[should_panic(expected = "at least one future frame")]
    fn no_future_frame_is_refused() {
        promote_partial_targets(&mut [] as &mut [Window], 8, 0);
    }
}
