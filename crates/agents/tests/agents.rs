//! Soundness of the benchmark through its scripted agents, on the 15-scenario test set of every
//! task (12 OOD + 3 ID starts), with 20 expert demos for the replay baseline:
//! - the expert solves every ID start and (nearly) every OOD start;
//! - the human rearranger brings (nearly) every OOD start back to an anchor state;
//! - open-loop replay of the nearest demo works in distribution but fails out of it, i.e. the
//!   OOD starts really are out of the demos' reach.
//!
//! It also checks that recording expert demos is deterministic.

use reset_agents::eval::{agent_rates, expert_demos, AgentRates};
use reset_sim::{ScenarioSet, TaskId};

const N_DEMOS: usize = 20;

fn rates(task: TaskId) -> AgentRates {
    let mut ticks = 0;
    let r = agent_rates(task, ScenarioSet::Test, N_DEMOS, 0, || ticks += 1).expect("runs");
    assert_eq!(ticks, 15, "{task}: one tick per scenario");
    eprintln!("{task}: {r:?}");
    r
}

/// The thresholds every task must meet.
fn check(task: TaskId) {
    let r = rates(task);
    assert_eq!(
        (r.n_ood, r.n_id, r.n_demos),
        (12, 3, N_DEMOS),
        "{task}: {r:?}"
    );
    assert_eq!(r.expert_id, 1.0, "{task}: expert fails an ID start: {r:?}");
    assert!(
        r.expert_ood >= 0.9,
        "{task}: expert OOD rate too low: {r:?}"
    );
    assert!(
        r.human_anchor_ood >= 0.9,
        "{task}: human anchor rate too low: {r:?}"
    );
    assert!(
        r.replay_ood <= 0.2,
        "{task}: replay solves OOD starts: {r:?}"
    );
    assert!(
        r.replay_id - r.replay_ood >= 0.4,
        "{task}: replay does not separate ID from OOD: {r:?}"
    );
}

#[test]
fn carrot_bowl_rates() {
    check(TaskId::CarrotBowl);
}

#[test]
fn reveal_block_rates() {
    check(TaskId::RevealBlock);
}

#[test]
fn screwdriver_rack_rates() {
    check(TaskId::ScrewdriverRack);
}

#[test]
fn serve_rates() {
    check(TaskId::Serve);
}

#[test]
fn same_seed_records_identical_demos() {
    for task in TaskId::ALL {
        let a = expert_demos(task, 3, 7).expect("records");
        let b = expert_demos(task, 3, 7).expect("records");
        assert_eq!(a.len(), 3);
        for (i, (da, db)) in a.iter().zip(&b).enumerate() {
            assert!(!da.actions.is_empty(), "{task} demo {i} is empty");
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(
                bits(&da.features),
                bits(&db.features),
                "{task} demo {i} features"
            );
            assert_eq!(da.actions.len(), db.actions.len(), "{task} demo {i} length");
            for (t, (x, y)) in da.actions.iter().zip(&db.actions).enumerate() {
                assert_eq!(
                    bits(&x.to_vec()),
                    bits(&y.to_vec()),
                    "{task} demo {i} step {t}"
                );
            }
        }
        // A different seed draws different starts.
        let c = expert_demos(task, 3, 8).expect("records");
        assert_ne!(
            a[0].features, c[0].features,
            "{task}: seeds 7 and 8 gave the same start"
        );
    }
}
