//! How the simulator's tasks train their networks: the flow generator's augmentation, group
//! head, steps and turn members, and what the score network does with the anchor states.
//! The benchmark trains with these, and so does `reset-il train all` for a simulator task;
//! each choice's doc comment says what it was measured against.

use reset_sim::TaskId;

use crate::train::GroupHead;

/// How the benchmark trains `task`'s flow generator, given the scale's step count: the
/// augmentation, the group head and the steps.
///
/// screwdriver_rack's action is a turn in place of an object that covers five of the 400
/// query points. Trained like the others (every point alike, 800 steps), its generator
/// predicted almost no turn: on the validation set's 80 rotated starts the controller's first
/// rotation was a median 2% of the needed one and went the wrong way on 23 of them. With the
/// moving points weighted as much as the still ones, the videos also shifted by up to one
/// grid cell (a turn in place is the same turn anywhere; the other tasks bring objects to
/// fixed places, which a shift would move) and three times the steps, it turned 78 of 80 the
/// right way, and ReSET's validation anchor rate rose from 19% to 55% and its success from 11%
/// to 19% (README, flow generator).
///
/// Twice the steps, not three times (since 2026-12-24): the turns over-fit. Over three flow
/// seeds on `out/bench/v11`'s data (`eval --no-base`, extended / validation), 1,600 steps
/// left the screwdriver in an anchor state on a mean 82.9 / 79.2% of the OOD starts, 2,400
/// on 74.2 / 75.0% (4,800 on seed 0: 65 / 58.75%), though its held-out flow MSE falls with
/// the steps.
///
/// With two turn members (since 2026-12-25, forty-first session): generators of seeds 1 and 2
/// at the plan's flow steps (800 in the full benchmark, 80 s each alone), whose flows for the
/// observed grid and a cell up and down add six turn readings to the generator's nine
/// (`reset_policy::reset`, `is_member_shift`). The first turn's error is the miss there, and
/// it differs from seed to seed: over three 1,600-step seeds the anchors without the base
/// policy spread 76–85%. On `out/bench/v26`'s runs (extended / validation): 85 / 82.5% alone,
/// 92.5 / 88.75% with the members, 95 / 90% with all nine of their grids (too slow for
/// the 50 ms decision), 88.75 / 87.5% for three 800-step generators alone.
///
/// carrot_bowl's and serve's generators have the group head (`train flow --group-head`):
/// people bring the bowl, or the plate, to one place, which the head learns as one constant.
/// On 40 videos of another seed carrot_bowl's end point came within 2 cm on 65% of actions
/// against 5% (median 1.6 cm against 3.4 cm); reveal_block's on 11% against 4%, but with a
/// larger median error and flow MSE, so it kept the plain head (README, flow generator).
/// serve's head chooses between two places by the plate that moves (`--group-places 2`):
/// asked for the burger, people bring its plate home when it is far but the banana's plate
/// to *its* spot when it is stacked on the burger's, which one place per instruction cannot
/// say. With the object-state tracks following the drawing order (twenty-fourth session),
/// ReSET's serve OOD success rose 36.25% → 41.25% on the validation set's 80 starts and
/// 37.5% → 42.5% on the extended test set's (README, the benchmark). On the earlier, broken
/// serve flows the two places had cost 21 points.
///
/// reveal_block's chooses between two places too (since 2026-12-24, thirty-fourth session):
/// people set the lid down at one spot and the cup at another. With the members moving as one
/// at inference, over two flow seeds on `out/bench/v11`'s data, scored on 40 fresh videos
/// (`data gen --human 40 --seed 1`, 53 actions): end within 2 cm 0.245 / 0.245 against 0.0 /
/// 0.0 with the plain head, median 3.85 / 3.47 cm against 5.46 / 4.83, flow MSE 0.98 / 0.96
/// px² against 1.52 / 1.26, right object 1.00 against 0.98 / 1.00; without the base policy
/// (extended / validation) 98.75 / 100% on both seeds against 97.5 / 98.75% and 95 / 98.75%.
pub(crate) fn flow_recipe(task: TaskId, steps: u64) -> FlowRecipe {
    use crate::train::{FlowAugment, MotionBalance};
    let plain = FlowRecipe {
        augment: FlowAugment::NONE,
        group: GroupHead::Off,
        steps,
        members: 0,
    };
    match task {
        TaskId::ScrewdriverRack => FlowRecipe {
            augment: FlowAugment {
                views: 1,
                balance: MotionBalance::Full,
                shift: 1,
            },
            steps: 2 * steps,
            members: 2,
            ..plain
        },
        TaskId::CarrotBowl => FlowRecipe {
            group: GroupHead::PerInstruction,
            ..plain
        },
        TaskId::Serve | TaskId::RevealBlock => FlowRecipe {
            group: GroupHead::Chosen(2),
            ..plain
        },
    }
}

/// What `task`'s score network does with the demos' first frames: serve's learns four fifths
/// of them as anchor states (`train score --learn-anchors`), the others only judge against
/// them, as the paper, which learns the score from human videos alone.
///
/// Why serve: it is the one task whose demos start in states its people never make. Half its
/// demos start with the plate not asked for elsewhere on the table, while its people always
/// leave that plate on its spot, so a network learnt from the videos alone reads "a plate
/// away from its spot" as a scene to rearrange whichever plate it is; its anchors scored up to
/// 4.6 and far plates at the minimum distance as low as 3.8. Over four splits (`train score
/// --task serve --seed 0..3` on `out/bench/v11`'s data, each evaluated without the base policy
/// with v13's flow generator and reduction policy, extended / validation), learning them
/// raised the anchor rate from a mean 80.0 / 80.3% to 85.0 / 85.3%, held-out AUROC from
/// 0.94 to 0.99 and Spearman from 0.81 to 0.85, and split 3 no longer collapses (68.75 /
/// 65% against 87.5 / 86.25%). screwdriver_rack's, learnt the same way, did not gain (83.75 /
/// 76.25% against 85 / 76.25%, split 0).
pub(crate) fn score_anchors(task: TaskId) -> crate::train::ScoreAnchors {
    match task {
        TaskId::Serve => crate::train::ScoreAnchors::Learned,
        _ => crate::train::ScoreAnchors::HeldOutOnly,
    }
}

/// How the benchmark trains one task's flow generator ([`flow_recipe`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct FlowRecipe {
    pub augment: crate::train::FlowAugment,
    pub group: GroupHead,
    pub steps: u64,
    /// Turn members: more generators of the same recipe from the next seeds, at the plan's
    /// flow steps, whose flows add turn readings (`RUNS/TASK/flow-2`, …).
    pub members: usize,
}
