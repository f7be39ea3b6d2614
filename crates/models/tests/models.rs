//! The three ReSET networks: output shapes, same seed ⇒ same output, and that a few AdamW
//! steps fit a tiny fixed batch (the architectures can learn what they are for).

use burn::tensor::{Device, Int, Tensor, TensorData};
use reset_models::flow_generator::FlowGeneratorConfig;
use reset_models::reduction::{ReductionConfig, ReductionPolicy};
use reset_models::score::{ScoreConfig, ScoreNet};
use reset_nn::train::{adamw, train_step};
use reset_nn::{Init, NnRng};

fn random<const D: usize>(shape: [usize; D], seed: u64, dev: &Device) -> Tensor<D> {
    let mut r = NnRng::new(seed);
    let n: usize = shape.iter().product();
    let v: Vec<f32> = (0..n).map(|_| r.normal() as f32).collect();
    Tensor::from_data(TensorData::new(v, shape), dev)
}

fn values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().try_to_vec::<f32>().unwrap()
}

#[test]
fn score_net_shapes_determinism_and_fit() {
    let dev = Device::flex().autodiff();
    let cfg = ScoreConfig::cpu(8).with_d_model(16).with_n_heads(2);
    let mut net = cfg.init(&mut Init::new(&dev, 1));
    let grid = random([4, 5, 5, 8], 2, &dev);
    let out = net.forward(grid.clone(), None);
    assert_eq!(out.dims(), [4]);
    let again = cfg
        .init(&mut Init::new(&dev, 1))
        .forward(grid.clone(), None);
    assert_eq!(values(out), values(again), "same seed, same scores");
    // An even grid is pooled 2×2 first: a 4×4 grid whose 2×2 blocks are constant scores as
    // its pooled 2×2 grid does (pooling off).
    let coarse = random([1, 2, 2, 8], 9, &dev);
    let fine = coarse
        .clone()
        .reshape([1, 2, 1, 2, 1, 8])
        .repeat_dim(2, 2)
        .repeat_dim(4, 2)
        .reshape([1, 4, 4, 8]);
    let pooled = values(net.forward(fine, None));
    let unpooled = ScoreNet {
        pool: 1,
        ..net.clone()
    };
    let direct = values(unpooled.forward(coarse, None));
    assert!(
        (pooled[0] - direct[0]).abs() < 1e-5,
        "{pooled:?} vs {direct:?}"
    );
    let labels = Tensor::<1>::from_data(TensorData::new(vec![10.0f32, 7.5, 2.5, 0.0], [4]), &dev);
    let mut optim = adamw(0.0);
    let first: f32 = net.loss(grid.clone(), None, labels.clone()).into_scalar();
    for step in 0..60 {
        let loss = net.loss(grid.clone(), None, labels.clone());
        net = train_step(net, &mut optim, loss, 3e-3, Some(1.0), step)
            .unwrap()
            .0;
    }
    let last: f32 = net.loss(grid, None, labels).into_scalar();
    assert!(last < 0.1 * first, "score loss {first} → {last}");
}

#[test]
fn score_net_tells_where_an_object_lies_only_with_its_grid_position() {
    // Two scenes with the same patches in different places: one object patch at the top left
    // or at the bottom right of an otherwise uniform 4×4 grid (pooling off).
    let dev = Device::flex().autodiff();
    let background = random([1, 1, 1, 8], 5, &dev);
    let object = random([1, 1, 1, 8], 6, &dev);
    let scene = |at: usize| {
        let cells: Vec<Tensor<4>> = (0..16)
            .map(|k| {
                if k == at {
                    object.clone()
                } else {
                    background.clone()
                }
            })
            .collect();
        Tensor::cat(cells, 0).reshape([1, 4, 4, 8])
    };
    let grid = Tensor::cat(vec![scene(0), scene(15)], 0);
    let labels = Tensor::<1>::from_data(TensorData::new(vec![10.0f32, 0.0], [2]), &dev);
    let cfg = ScoreConfig::cpu(8)
        .with_d_model(16)
        .with_n_heads(2)
        .with_pool(1);
    // Without positions, attention and pooling see a set: both scenes score exactly alike.
    let blind = cfg
        .clone()
        .with_grid_position(false)
        .init(&mut Init::new(&dev, 4));
    let same = values(blind.forward(grid.clone(), None));
    assert!((same[0] - same[1]).abs() < 1e-5, "{same:?}");
    // With them, the network fits opposite labels.
    let mut net = cfg.init(&mut Init::new(&dev, 4));
    let mut optim = adamw(0.0);
    for step in 0..150 {
        let loss = net.loss(grid.clone(), None, labels.clone());
        net = train_step(net, &mut optim, loss, 3e-3, Some(1.0), step)
            .unwrap()
            .0;
    }
    let got = values(net.forward(grid, None));
    assert!(got[0] > 8.0 && got[1] < 2.0, "{got:?}");
}

#[test]
fn score_net_conditioned_on_the_instruction_tells_the_same_scene_apart() {
    // One scene, two instructions, opposite labels: only the instruction embedding can fit it.
    let dev = Device::flex().autodiff();
    let cfg = ScoreConfig::cpu(8)
        .with_d_model(16)
        .with_n_heads(2)
        .with_n_instructions(2);
    let mut net = cfg.init(&mut Init::new(&dev, 3));
    let scene = random([1, 4, 4, 8], 4, &dev);
    let grid = scene.repeat_dim(0, 2);
    let ids = || {
        Some(Tensor::<1, Int>::from_data(
            TensorData::new(vec![0i64, 1], [2]),
            &dev,
        ))
    };
    let labels = Tensor::<1>::from_data(TensorData::new(vec![10.0f32, 0.0], [2]), &dev);
    let mut optim = adamw(0.0);
    for step in 0..150 {
        let loss = net.loss(grid.clone(), ids(), labels.clone());
        net = train_step(net, &mut optim, loss, 3e-3, Some(1.0), step)
            .unwrap()
            .0;
    }
    let scores = values(net.forward(grid.clone(), ids()));
    assert!(
        scores[0] > 8.0 && scores[1] < 2.0,
        "instruction-conditioned scores {scores:?}"
    );
    // Without an instruction the embedding is left out: both rows score alike.
    let plain = values(net.forward(grid, None));
    assert!((plain[0] - plain[1]).abs() < 1e-5, "{plain:?}");
}

#[test]
fn flow_generator_shapes_instruction_and_fit() {
    let cfg = FlowGeneratorConfig::cpu(4)
        .with_d_model(16)
        .with_n_heads(2)
        .with_n_blocks(1)
        .with_steps(3)
        .with_n_instructions(2);
    fit_flow_generator(cfg.clone());
    // The group head (the members of the moving object move as one) fits the same data.
    let grouped = cfg.with_group_head(Some(0.1));
    fit_flow_generator(grouped.clone());
    // And so does the group head that chooses among places by the members.
    let chosen = grouped.with_group_places(Some(2));
    fit_flow_generator(chosen.clone());
    // And the one the trainer builds for chosen places: by the members' look, one place.
    fit_flow_generator(
        chosen
            .with_choice_by_appearance(Some(true))
            .with_hard_choice(Some(true)),
    );
}

fn fit_flow_generator(cfg: FlowGeneratorConfig) {
    let dev = Device::flex().autodiff();
    let mut net = cfg.init(&mut Init::new(&dev, 3));
    let grid = random([2, 20, 20, 4], 4, &dev);
    let ids = Tensor::<1, Int>::from_data(TensorData::new(vec![0i64, 1], [2]), &dev);
    let out = net.forward(grid.clone(), Some(ids.clone()));
    assert_eq!(out.dims(), [2, 3, 400, 2]);
    // The instruction changes the prediction.
    let other = Tensor::<1, Int>::from_data(TensorData::new(vec![1i64, 0], [2]), &dev);
    assert_ne!(values(out), values(net.forward(grid.clone(), Some(other))));
    // Target: the top-left 5×5 group (points in rows 0..5, cols 0..5) moves +6 px in x.
    let mut target = vec![0.0f32; 2 * 3 * 400 * 2];
    for b in 0..2 {
        for t in 0..3 {
            for row in 0..5 {
                for col in 0..5 {
                    target[((b * 3 + t) * 400 + row * 20 + col) * 2] = 6.0;
                }
            }
        }
    }
    let target = Tensor::<4>::from_data(TensorData::new(target, [2, 3, 400, 2]), &dev);
    // Every point counted except (0, 1), whose target is made absurd: masked, it must not
    // pull the fit.
    let mut mask = vec![1.0f32; 2 * 3 * 400];
    let mut target_v = values(target.clone());
    for b in 0..2 {
        for t in 0..3 {
            mask[(b * 3 + t) * 400 + 1] = 0.0;
            target_v[((b * 3 + t) * 400 + 1) * 2] = 1000.0;
        }
    }
    let target = Tensor::<4>::from_data(TensorData::new(target_v, [2, 3, 400, 2]), &dev);
    let mask = Tensor::<3>::from_data(TensorData::new(mask, [2, 3, 400]), &dev);
    let mut optim = adamw(0.0);
    let first: f32 = net
        .loss(
            grid.clone(),
            Some(ids.clone()),
            target.clone(),
            mask.clone(),
        )
        .into_scalar();
    for step in 0..200 {
        let loss = net.loss(
            grid.clone(),
            Some(ids.clone()),
            target.clone(),
            mask.clone(),
        );
        net = train_step(net, &mut optim, loss, 1e-2, Some(1.0), step)
            .unwrap()
            .0;
    }
    let last: f32 = net
        .loss(grid.clone(), Some(ids.clone()), target, mask)
        .into_scalar();
    assert!(
        last < 0.1 * first,
        "flow loss {first} → {last} (group head {:?}, places {:?})",
        cfg.group_head,
        cfg.group_places
    );
    // And the fitted flow is where the target put it: point (0, 0) moves, point (19, 19) not.
    let f = values(net.forward(grid, Some(ids)));
    assert!(
        f[0] > 3.0 && f[(399) * 2].abs() < 3.0,
        "{} {}",
        f[0],
        f[399 * 2]
    );
    // The masked point (0, 1) learned like its group, not toward 1000 px.
    assert!(f[2] < 20.0, "masked point {}", f[2]);
}

#[test]
fn reduction_policy_shapes_and_fit() {
    let dev = Device::flex().autodiff();
    let cfg = ReductionConfig::cpu(8).with_d_model(32).with_steps(3);
    let mut net = cfg.init(&mut Init::new(&dev, 5));
    // Three flows: a patch moving right (push), far and fast (pick), turning (rotate-ish).
    let mut flow = vec![0.0f32; 3 * 3 * 400 * 2];
    let at = |sample: usize, t: usize, point: usize| ((sample * 3 + t) * 400 + point) * 2;
    for t in 0..3 {
        for p in [42usize, 43, 62, 63] {
            flow[at(0, t, p)] = 5.0;
            flow[at(1, t, p + 200) + 1] = 20.0;
            flow[at(2, t, p + 10)] = if p % 2 == 0 { 3.0 } else { -3.0 };
        }
    }
    let flow = Tensor::<4>::from_data(TensorData::new(flow, [3, 3, 400, 2]), &dev);
    let image = random([3, 4, 4, 8], 6, &dev);
    let keep = Tensor::<1>::ones([3], &dev);
    let out = net.forward(flow.clone(), image.clone(), keep.clone());
    assert_eq!((out.logits.dims(), out.params.dims()), ([3, 3], [3, 5]));
    let classes = Tensor::<1, Int>::from_data(TensorData::new(vec![0i64, 1, 2], [3]), &dev);
    let p: Vec<f32> = [
        [0.1, 0.0, 0.2, 0.0, 0.0],
        [0.0, -0.1, 0.0, 0.2, 0.5],
        [0.1, 0.1, 0.1, 0.1, 1.0],
    ]
    .iter()
    .flat_map(|&q| ReductionPolicy::normalize_params(q))
    .collect();
    let params = Tensor::<2>::from_data(TensorData::new(p, [3, 5]), &dev);
    let mut optim = adamw(0.0);
    // Trained and judged without the image token: the flow alone must decide.
    let dropped = Tensor::<1>::zeros([3], &dev);
    for step in 0..80 {
        let out = net.forward(flow.clone(), image.clone(), dropped.clone());
        let loss = net.loss(&out, classes.clone(), params.clone());
        net = train_step(net, &mut optim, loss, 3e-3, Some(1.0), step)
            .unwrap()
            .0;
    }
    let out = net.forward(flow, image, Tensor::<1>::zeros([3], &dev));
    let logits = values(out.logits);
    for (b, want) in [0usize, 1, 2].into_iter().enumerate() {
        let row = &logits[b * 3..b * 3 + 3];
        let got = (0..3).max_by(|&i, &j| row[i].total_cmp(&row[j])).unwrap();
        assert_eq!(
            got, want,
            "sample {b}: logits {row:?} (image dropped: the flow decides)"
        );
    }
    let back = ReductionPolicy::denormalize_params(ReductionPolicy::normalize_params([
        0.1, -0.2, 0.3, 0.0, 1.0,
    ]));
    assert!((back[1] + 0.2).abs() < 1e-6 && (back[4] - 1.0).abs() < 1e-6);
}

/// A `steps`-step flow `[1, steps, 400, 2]` that moves the 20×20 grid's points (11.2 px
/// cells, centres at `(c + 0.5) · 11.2`) selected by `moves` along `at(s, p)`, the position
/// of point `p` after `s` of `steps` steps.
fn grid_flow(
    steps: usize,
    moves: impl Fn(usize) -> bool,
    at: impl Fn(f32, [f32; 2]) -> [f32; 2],
) -> Tensor<4> {
    let mut flow = vec![0.0f32; steps * 400 * 2];
    for p in (0..400).filter(|&p| moves(p)) {
        let q = [(p % 20) as f32 * 11.2 + 5.6, (p / 20) as f32 * 11.2 + 5.6];
        for s in 0..steps {
            let (a, b) = (
                at(s as f32 / steps as f32, q),
                at((s + 1) as f32 / steps as f32, q),
            );
            flow[(s * 400 + p) * 2] = b[0] - a[0];
            flow[(s * 400 + p) * 2 + 1] = b[1] - a[1];
        }
    }
    Tensor::from_data(TensorData::new(flow, [1, steps, 400, 2]), &Device::flex())
}

#[test]
fn motion_summary_recovers_a_turn_about_a_point_and_a_slide() {
    // A 4×4 block of points (columns and rows 8–11, x and y 95.2–128.8 px) turned by 30°
    // about c = (100, 100) px, on the block but off its points: the fixed point is c, so
    // its offset from the moved points' centroid a is c − a. The moved points are those
    // whose path (∝ distance to c) exceeds 0.3 of the longest.
    let block = |p: usize| (8..12).contains(&(p % 20)) && (8..12).contains(&(p / 20));
    let (c, th) = ([100.0f32, 100.0], 30f32.to_radians());
    let turn = |f: f32, q: [f32; 2]| {
        let (dx, dy) = (q[0] - c[0], q[1] - c[1]);
        let (cs, sn) = ((f * th).cos(), (f * th).sin());
        [c[0] + cs * dx - sn * dy, c[1] + sn * dx + cs * dy]
    };
    let pts: Vec<[f32; 2]> = (0..400)
        .filter(|&p| block(p))
        .map(|p| [(p % 20) as f32 * 11.2 + 5.6, (p / 20) as f32 * 11.2 + 5.6])
        .collect();
    let r = |q: &[f32; 2]| (q[0] - c[0]).hypot(q[1] - c[1]);
    let far = pts.iter().map(r).fold(0.0, f32::max);
    let moved: Vec<[f32; 2]> = pts.into_iter().filter(|q| r(q) > 0.3 * far).collect();
    assert!(moved.len() < 16, "the points nearest the pivot barely move");
    let k = moved.len() as f32;
    let a = [
        moved.iter().map(|q| q[0]).sum::<f32>() / k,
        moved.iter().map(|q| q[1]).sum::<f32>() / k,
    ];
    let v = [c[0] - a[0], c[1] - a[1]];
    let vlen = v[0].hypot(v[1]);
    let near = |a: f32, b: f32, tol: f32| (a - b).abs() < tol;
    let check = |m: &[f32], what: &str| {
        assert_eq!(m.len(), reset_models::reduction::MOTION_FEATURES);
        assert!(near(m[0], 1.0 / 6.0, 1e-4), "{what}: θ/π {}", m[0]);
        assert!(
            near(m[1], 0.5, 1e-4) && near(m[2], 1.0 - th.cos(), 1e-4),
            "{what}"
        );
        assert!(
            near(m[3], v[0] / (vlen + 20.0), 1e-3) && near(m[4], v[1] / (vlen + 20.0), 1e-3),
            "{what}: fixed-point offset {:?}, want {v:?}",
            &m[3..5]
        );
        assert!(
            near(m[5], (1.0 + vlen / 20.0).ln(), 1e-3),
            "{what}: {}",
            m[5]
        );
    };
    let m = values(ReductionPolicy::motion_summary(
        grid_flow(3, block, turn),
        20,
    ));
    check(&m, "turn");

    // The same turn with every other point drifting 2 px over the three steps, as a
    // generator's flow does: the drift passes the absolute 1.2 px threshold but not 0.3 of
    // the longest path, so the fit still sees the turn.
    let on_block = |q: [f32; 2]| (95.0..129.0).contains(&q[0]) && (95.0..129.0).contains(&q[1]);
    let drifting = |f: f32, q: [f32; 2]| {
        if on_block(q) {
            turn(f, q)
        } else {
            [q[0] + 2.0 * f, q[1]]
        }
    };
    let m = values(ReductionPolicy::motion_summary(
        grid_flow(3, |_| true, drifting),
        20,
    ));
    check(&m, "turn with a drifting table");

    // The block slid 30 px right: no turn, the fixed point far off.
    let m = values(ReductionPolicy::motion_summary(
        grid_flow(3, block, |f, q| [q[0] + 30.0 * f, q[1]]),
        20,
    ));
    assert!(near(m[0], 0.0, 1e-5) && near(m[1], 0.0, 1e-5) && near(m[2], 0.0, 1e-5));
    assert!(
        m[5] > 5.0,
        "a slide's fixed point is far: log distance {}",
        m[5]
    );

    // Nothing moved: no turn, no offset, every number finite.
    let m = values(ReductionPolicy::motion_summary(
        grid_flow(3, |_| false, |_, q| q),
        20,
    ));
    assert!(m.iter().all(|v| v.is_finite()), "{m:?}");
    assert!(m.iter().all(|v| v.abs() < 1e-5), "{m:?}");
}

#[test]
fn a_reduction_config_saved_before_the_motion_token_loads_without_it() {
    let mut saved = serde_json::to_value(ReductionConfig::cpu(8)).unwrap();
    saved.as_object_mut().unwrap().remove("motion_token");
    let old: ReductionConfig = serde_json::from_value(saved).unwrap();
    assert_eq!(old.motion_token, None);
    let net = old
        .with_d_model(16)
        .with_n_heads(2)
        .init(&mut Init::new(&Device::flex(), 1));
    assert!(net.motion_proj.is_none());
    let out = net.forward(
        Tensor::zeros([1, 17, 400, 2], &Device::flex()),
        Tensor::zeros([1, 4, 4, 8], &Device::flex()),
        Tensor::ones([1], &Device::flex()),
    );
    assert_eq!(out.logits.dims(), [1, 3]);
}

#[test]
fn param_base_is_where_the_moved_points_start_and_end_and_their_turn() {
    let near = |a: f32, b: f32| (a - b).abs() < 1e-4;
    // The 4×4 block of columns 8–11, rows 4–7 (centroid x = 9.5 · 11.2 + 5.6 = 112 px,
    // y = 5.5 · 11.2 + 5.6 = 67.2 px) slid 33.6 px right and 22.4 px down: in image units
    // (px / 112 − 1) it starts at (0, −0.4) and ends at (0.3, −0.2), no turn.
    let block = |p: usize| (8..12).contains(&(p % 20)) && (4..8).contains(&(p / 20));
    let slide = values(ReductionPolicy::param_base(
        grid_flow(4, block, |f, q| [q[0] + 33.6 * f, q[1] + 22.4 * f]),
        20,
    ));
    let want = [0.0, -0.4, 0.3, -0.2, 0.0];
    assert!(
        slide.iter().zip(want).all(|(&a, b)| near(a, b)),
        "{slide:?}"
    );
    // The same block turned 45° about its centroid: it starts and ends there, and the
    // image-plane turn is 45° / 180° = 0.25.
    let c = [112.0f32, 67.2];
    let th = 45f32.to_radians();
    let turn = |f: f32, q: [f32; 2]| {
        let (dx, dy) = (q[0] - c[0], q[1] - c[1]);
        let (cs, sn) = ((f * th).cos(), (f * th).sin());
        [c[0] + cs * dx - sn * dy, c[1] + sn * dx + cs * dy]
    };
    let turned = values(ReductionPolicy::param_base(grid_flow(4, block, turn), 20));
    let want = [0.0, -0.4, 0.0, -0.4, 0.25];
    assert!(
        turned.iter().zip(want).all(|(&a, b)| near(a, b)),
        "{turned:?}"
    );
    // Nothing moved: the frame's centre, no turn.
    let still = values(ReductionPolicy::param_base(
        grid_flow(4, |_| false, |_, q| q),
        20,
    ));
    assert!(still.iter().all(|v| near(*v, 0.0)), "{still:?}");
}

#[test]
fn an_image_unit_reduction_policy_predicts_offsets_from_the_param_base() {
    let dev = Device::flex();
    let net = ReductionConfig::cpu(8)
        .with_d_model(16)
        .with_n_heads(2)
        .with_image_params(Some(true))
        .init(&mut Init::new(&dev, 3));
    assert!(net.image_params());
    let plain = ReductionConfig::cpu(8)
        .with_d_model(16)
        .with_n_heads(2)
        .with_image_params(None)
        .init(&mut Init::new(&dev, 3));
    assert!(
        !plain.image_params(),
        "runs saved before the field: table units"
    );
    let block = |p: usize| (8..12).contains(&(p % 20)) && (4..8).contains(&(p / 20));
    let flow = grid_flow(17, block, |f, q| [q[0] + 33.6 * f, q[1] + 22.4 * f]);
    let image = random([1, 20, 20, 8], 4, &dev);
    let keep = Tensor::<1>::ones([1], &dev);
    let with = values(
        net.forward(flow.clone(), image.clone(), keep.clone())
            .params,
    );
    let without = values(plain.forward(flow.clone(), image, keep).params);
    let base = values(ReductionPolicy::param_base(flow, 20));
    // The same seed draws the same weights, so the two heads differ by the base alone.
    for k in 0..5 {
        assert!(
            (with[k] - without[k] - base[k]).abs() < 1e-5,
            "param {k}: {} − {} ≠ {}",
            with[k],
            without[k],
            base[k]
        );
    }
}
