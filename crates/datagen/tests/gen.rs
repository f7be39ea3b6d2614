//! Generation of the three data sources: the right episodes and columns, byte-identical
//! output for the same seed, and resume by reusing finished datasets.

use reset_datagen::*;
use reset_dataset::LeRobotDataset;
use reset_sim::TaskId;
use std::path::{Path, PathBuf};

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("reset-datagen-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn files(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).unwrap().flatten() {
        let p = e.path();
        if p.is_dir() {
            out.extend(files(&p));
        } else {
            out.push(p);
        }
    }
    out.sort();
    out
}

#[test]
fn demos_human_and_play_have_the_right_contents() {
    let out = tmp("contents");
    let r = generate_task_source(&out, Source::DemosMix, TaskId::RevealBlock, 5, 3, || {}).unwrap();
    assert_eq!(r.episodes, 5);
    assert_eq!(r.agent_rate, Some(1.0));
    let ds = LeRobotDataset::open(&r.path).unwrap();
    let ood: Vec<i64> = (0..5)
        .map(|k| {
            ds.episode(k)
                .unwrap()
                .get("sim.start_ood")
                .unwrap()
                .i64()
                .unwrap()[0]
        })
        .collect();
    assert_eq!(ood, vec![1, 1, 1, 1, 0], "the test mix is 4 OOD : 1 ID");
    let e = ds.episode(0).unwrap();
    assert_eq!(e.task, "pick up the block");
    assert_eq!(e.get("action").unwrap().width(), 5);
    assert_eq!(ds.frames(0, CAMERA).unwrap().len(), e.len());

    let h = generate_task_source(&out, Source::Human, TaskId::Serve, 2, 3, || {}).unwrap();
    let ds = LeRobotDataset::open(&h.path).unwrap();
    assert!(
        ds.info.features.get("action").is_none(),
        "human videos are action-agnostic"
    );
    assert!(ds.info.features.get("observation.state").is_none());
    assert!(ds.tasks.iter().all(|t| t.starts_with("serve ")));

    let p = generate_play(&out, 1.5, 3, || {}).unwrap();
    assert_eq!((p.episodes, p.frames), (2, 900));
    let ds = LeRobotDataset::open(&p.path).unwrap();
    let e = ds.episode(1).unwrap();
    let classes = e.get("play.primitive_class").unwrap().i64().unwrap();
    assert!(classes.iter().any(|&c| c >= 0), "play executes primitives");
    let idx = e.get("play.primitive_index").unwrap().i64().unwrap();
    let recorded: Vec<i64> = idx.iter().copied().filter(|&i| i >= 0).collect();
    assert!(
        recorded.windows(2).all(|w| w[1] >= w[0]),
        "primitive index never decreases"
    );
    assert!(
        recorded.last().is_some_and(|&i| i > 3),
        "several primitives per minute"
    );
    // The primitive the episode's end cuts off is recorded as between primitives.
    assert_eq!(idx.last(), Some(&-1), "the last frame is in no primitive");
}

#[test]
fn same_seed_gives_byte_identical_datasets_and_resume_reuses() {
    let (a, b) = (tmp("det-a"), tmp("det-b"));
    for out in [&a, &b] {
        generate_task_source(out, Source::DemosId, TaskId::CarrotBowl, 2, 7, || {}).unwrap();
        generate_play(out, 0.2, 7, || {}).unwrap();
    }
    let (fa, fb) = (files(&a), files(&b));
    assert_eq!(fa.len(), fb.len());
    for (x, y) in fa.iter().zip(&fb) {
        assert_eq!(x.strip_prefix(&a).unwrap(), y.strip_prefix(&b).unwrap());
        assert_eq!(
            std::fs::read(x).unwrap(),
            std::fs::read(y).unwrap(),
            "{} differs",
            x.display()
        );
    }
    let again = generate_task_source(&a, Source::DemosId, TaskId::CarrotBowl, 2, 7, || {
        panic!("regenerated")
    })
    .unwrap();
    assert!(again.reused);
    // What a later stage checks before reading it: there, with this amount and seed.
    let cb = Some(TaskId::CarrotBowl);
    assert!(reset_datagen::is_generated(&a, Source::DemosId, cb, 2.0, 7));
    assert!(reset_datagen::is_generated(
        &a,
        Source::Play,
        None,
        0.2f32 as f64,
        7
    ));
    assert!(!reset_datagen::is_generated(
        &a,
        Source::DemosId,
        cb,
        3.0,
        7
    ));
    assert!(!reset_datagen::is_generated(
        &a,
        Source::DemosId,
        cb,
        2.0,
        8
    ));
    assert!(!reset_datagen::is_generated(&a, Source::Human, cb, 2.0, 7));
    // Asked for another count or seed, or stamped by an older generator, the dataset is made
    // again instead of reused.
    let more = generate_task_source(&a, Source::DemosId, TaskId::CarrotBowl, 3, 7, || {}).unwrap();
    assert!(!more.reused);
    assert_eq!(more.episodes, 3);
    let stamp = a.join("carrot_bowl/demos_id/meta/reset_generator.json");
    std::fs::write(&stamp, r#"{"generator":0,"amount":3.0,"seed":7}"#).unwrap();
    let fresh = generate_task_source(&a, Source::DemosId, TaskId::CarrotBowl, 3, 7, || {}).unwrap();
    assert!(!fresh.reused);
    assert!(
        generate_task_source(&a, Source::DemosId, TaskId::CarrotBowl, 3, 7, || {})
            .unwrap()
            .reused
    );
    // A different seed gives different data.
    let c = tmp("det-c");
    generate_task_source(&c, Source::DemosId, TaskId::CarrotBowl, 2, 8, || {}).unwrap();
    let p = "carrot_bowl/demos_id/data/chunk-000/file-000.parquet";
    assert_ne!(
        std::fs::read(a.join(p)).unwrap(),
        std::fs::read(c.join(p)).unwrap()
    );
}

#[test]
fn play_and_human_datasets_become_training_samples() {
    use reset_datagen::samples::{human_flow_samples, play_samples, score_samples};
    use reset_tracks::{grid_queries, KltTracker, Sampling, Tracker};
    let out = tmp("samples");
    generate_play(&out, 0.2, 5, || {}).unwrap();
    generate_task_source(&out, Source::Human, TaskId::CarrotBowl, 2, 5, || {}).unwrap();
    let q = grid_queries(224, 224, 20);
    let play = LeRobotDataset::open(&Source::Play.dir(&out, None)).unwrap();
    let samples = play_samples(&play, Sampling::Even, |k, r| {
        let frames = play.frames(k, "observation.images.top").unwrap();
        let refs: Vec<&[u8]> = frames[r].iter().map(Vec::as_slice).collect();
        KltTracker::default().track(&refs, 224, 224, &q)
    })
    .unwrap();
    assert!(samples.len() >= 3, "{} play samples", samples.len());
    // The log labeller agrees with what the play agent executed.
    let agree = samples
        .iter()
        .filter(|s| s.executed == Some(s.label.class))
        .count();
    assert_eq!(agree, samples.len());
    assert!(samples
        .iter()
        .all(|s| s.flow.steps == 17 && s.flow.points == 400));
    let human = LeRobotDataset::open(&Source::Human.dir(&out, Some(TaskId::CarrotBowl))).unwrap();
    let scores = score_samples(&human).unwrap();
    assert_eq!(scores.len(), human.num_frames());
    assert!(scores.iter().any(|s| s.label == 0.0));
    let lens: Vec<usize> = (0..human.num_episodes())
        .map(|k| human.episode(k).unwrap().len())
        .collect();
    let flows = human_flow_samples(&lens, Sampling::Even, |k, r, grid| {
        let frames = human.frames(k, "observation.images.top").unwrap();
        let refs: Vec<&[u8]> = frames[r].iter().map(Vec::as_slice).collect();
        KltTracker::default().track(&refs, 224, 224, &grid_queries(224, 224, grid))
    })
    .unwrap();
    assert!(!flows.is_empty());
    // Every flow moves something by more than a pixel.
    assert!(flows
        .iter()
        .all(|f| (0..f.flow.points).any(|p| f.flow.total(p)[0].hypot(f.flow.total(p)[1]) > 1.0)));
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn the_frame_splitter_counts_the_actions_of_encoded_human_videos() {
    // Human videos as the dataset stores them (H.264, decoded): the frame splitter must find
    // as many actions as the exact object-state split, codec noise and all. reveal_block's
    // third variant ("both") takes two actions.
    use reset_datagen::play_labels::SPLIT_GRID;
    use reset_datagen::state_tracks::{clip_tracks, episode_states_and_draw_ranks};
    use reset_tracks::frame_split::{split_by_frames, FrameSplitConfig};
    use reset_tracks::grid_queries;
    use reset_tracks::split::{split_retracking, SplitConfig};
    let out = tmp("frame-split");
    generate_task_source(&out, Source::Human, TaskId::RevealBlock, 3, 7, || {}).unwrap();
    let human = LeRobotDataset::open(&Source::Human.dir(&out, Some(TaskId::RevealBlock))).unwrap();
    let q = grid_queries(224, 224, SPLIT_GRID);
    let mut counts = Vec::new();
    for k in 0..human.num_episodes() {
        let frames = human.frames(k, "observation.images.top").unwrap();
        let refs: Vec<&[u8]> = frames.iter().map(Vec::as_slice).collect();
        let by_frames = split_by_frames(&refs, 224, 224, &FrameSplitConfig::default()).unwrap();
        let (states, ranks) = episode_states_and_draw_ranks(&human, k).unwrap();
        let len = states.len();
        let by_states = split_retracking(len, &SplitConfig::default(), |s| {
            clip_tracks(&states, ranks.as_deref(), s..len, 224, &q, &[])
        })
        .unwrap();
        assert_eq!(
            by_frames.len(),
            by_states.len(),
            "episode {k}: {by_frames:?} against {by_states:?}"
        );
        counts.push(by_frames.len());
    }
    assert_eq!(counts, vec![1, 1, 2]);
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn human_videos_cycle_through_the_variants_and_the_instructions() {
    use reset_sim::{Embodiment, Episode};
    // Serve: two variants × two instructions; every pair equally often in 20 videos.
    let specs = episode_specs(Source::Human, TaskId::Serve, 20, 0);
    let mut pairs = std::collections::BTreeMap::new();
    for (i, spec) in specs.iter().enumerate() {
        let ep = Episode::build(spec, Embodiment::Human).unwrap();
        assert_eq!(
            ep.instruction,
            Episode::instruction_of(spec.task, spec.seed)
        );
        assert_eq!(ep.instruction, (i / 2) % 2, "video {i}");
        *pairs
            .entry((spec.start.label().to_string(), ep.instruction))
            .or_insert(0) += 1;
    }
    assert_eq!(pairs.len(), 4, "{pairs:?}");
    assert!(pairs.values().all(|&n| n == 5), "{pairs:?}");
    // A task with one instruction and one variant keeps its first training seed; the others
    // are chosen to spread the starts (next test).
    let one = episode_specs(Source::Human, TaskId::CarrotBowl, 6, 0);
    let seed = reset_sim::protocol::training_seed(0, "human", TaskId::CarrotBowl, 0);
    assert_eq!(one[0].seed, seed);
    let again = episode_specs(Source::Human, TaskId::CarrotBowl, 6, 0);
    assert_eq!(one, again, "the choice is deterministic");
}

#[test]
fn human_video_starts_spread_over_the_table() {
    use reset_sim::{Embodiment, Episode};
    // Serve's far plates, per instruction: five videos each in twenty. Left to the seeds,
    // two of the five far burger plates lay 1.6 cm apart and none in the table's left
    // corners; spread, no two are within 12 cm.
    let specs = episode_specs(Source::Human, TaskId::Serve, 20, 0);
    for instruction in 0..2 {
        let plates: Vec<(f32, f32)> = specs
            .iter()
            .filter(|s| s.start.label() == "plate_far")
            .filter_map(|s| {
                let ep = Episode::build(s, Embodiment::Human).unwrap();
                (ep.instruction == instruction).then(|| {
                    let kind = if instruction == 0 {
                        reset_sim::ObjectKind::BurgerPlate
                    } else {
                        reset_sim::ObjectKind::BananaPlate
                    };
                    let o = ep.scene.objects().iter().find(|o| o.kind == kind).unwrap();
                    (o.pose.x, o.pose.y)
                })
            })
            .collect();
        assert_eq!(plates.len(), 5, "{plates:?}");
        for (i, a) in plates.iter().enumerate() {
            for b in &plates[i + 1..] {
                let d = (a.0 - b.0).hypot(a.1 - b.1);
                assert!(
                    d > 0.12,
                    "instruction {instruction}: {a:?} and {b:?} {d} m apart"
                );
            }
        }
    }
    // A rod's heading counts with its direction: screwdriver_rack's people turn the
    // screwdriver each way about equally often (13 of 20 one way when a heading and its
    // opposite counted as one layout).
    let specs = episode_specs(Source::Human, TaskId::ScrewdriverRack, 20, 0);
    let counter_clockwise = specs
        .iter()
        .filter(|s| {
            let ep = Episode::build(s, Embodiment::Human).unwrap();
            let o = ep.scene.objects().iter();
            let mut o = o.filter(|o| o.kind == reset_sim::ObjectKind::Screwdriver);
            o.next().unwrap().pose.theta < 0.0
        })
        .count();
    assert!(
        (8..=12).contains(&counter_clockwise),
        "{counter_clockwise} of 20"
    );
}
