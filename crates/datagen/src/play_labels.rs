//! Labelling robot play and splitting human videos, checked against the simulator's truth.
//!
//! Two play labellers: one reads the end-effector log (`observation.state` = gripper x, y, θ,
//! close, press; the interaction is where the gripper is closed or pressed, its class from
//! which of the two and how far the gripper travelled versus turned), the other sees only the
//! point tracks ([`reset_tracks::label`]). Both are scored against the primitive that was
//! actually executed, and against each other. Human videos are split into actions by their
//! motion ([`reset_tracks::split`]) and the count compared with the primitives the scripted
//! human executed.

use std::ops::Range;

use crate::gt_tracks::GroundTruthTracker;
use crate::track_eval::{clip_from, Clip, GRID};
use crate::{GenError, IMAGE_SIZE};
use reset_agents::{run_episode, PlayAgent, RunOptions, ScriptedAgent};
use reset_render::Camera;
use reset_sim::protocol::training_seed;
use reset_sim::rng::derive_seed;
use reset_sim::{
    play, Embodiment, Episode, EpisodeSpec, ObjectKind, Primitive, PrimitiveClass, Scene, SimRng,
    Start, TaskId,
};
use reset_tracks::frame_split::{split_by_frames, FrameSplitConfig};
use reset_tracks::gripper::{read_gripper, GripState, GripperLook};
use reset_tracks::label::{label_play_clip, LabelConfig, MotionClass, PlayLabel};
use reset_tracks::split::{split_retracking, SplitConfig};
use reset_tracks::{grid_queries, TrackError, Tracks};
use serde::Serialize;

/// Primitives recorded per play scene (each becomes one clip).
pub const PRIMITIVES_PER_SCENE: usize = 3;

/// Query grid of the play clips the video-only labeller reads: denser than the networks'
/// 20×20, whose 11-px spacing misses small objects (a block, a carrot seen end on) entirely.
pub const LABEL_GRID: usize = 40;

/// One robot-play clip: exactly one primitive, from the scene before its first action to the
/// scene after its last.
pub struct PlayClip {
    /// Frames and ground-truth tracks.
    pub clip: Clip,
    /// The primitive that was executed.
    pub primitive: Primitive,
    /// The end-effector log, one `[x, y, θ, close, press]` per frame.
    pub state: Vec<[f32; 5]>,
}

/// One human video with the number of rearrangements the human made.
pub struct HumanVideo {
    /// Frames and ground-truth tracks.
    pub clip: Clip,
    /// The scene at every frame (for ground-truth tracks queried on any frame).
    pub scenes: Vec<Scene>,
    /// Primitives that moved something.
    pub actions: usize,
}

impl HumanVideo {
    /// Ground-truth tracks of frames `start..` queried on a `grid`×`grid` grid of frame
    /// `start`.
    pub fn truth_from(&self, start: usize, grid: usize) -> Result<Tracks, TrackError> {
        let queries = grid_queries(IMAGE_SIZE as usize, IMAGE_SIZE as usize, grid);
        let Some(first) = self.scenes.get(start) else {
            return Err(TrackError::Shape(format!(
                "frame {start} is past the video's {} frames",
                self.scenes.len()
            )));
        };
        let mut gt = GroundTruthTracker::new(first, IMAGE_SIZE, &queries);
        for s in &self.scenes[start + 1..] {
            gt.push(s);
        }
        gt.finish()
    }
}

/// `n` play scenes, [`PRIMITIVES_PER_SCENE`] primitive clips each (fewer when a scene runs
/// out of feasible primitives).
pub fn play_clips(n: usize, seed: u64) -> Result<Vec<PlayClip>, GenError> {
    let mut out = Vec::new();
    for i in 0..n {
        let mut scene = play::play_scene(&mut SimRng::new(derive_seed(
            seed,
            "play-labels/scene",
            i as u64,
        )));
        let mut agent = PlayAgent::new(derive_seed(seed, "play-labels/agent", i as u64));
        // Start the first primitive so the clip begins with it.
        let mut pending = agent.act_on(&scene);
        for _ in 0..PRIMITIVES_PER_SCENE {
            let (Some(first_action), Some(primitive)) = (pending, agent.current_primitive()) else {
                break;
            };
            let start = scene.clone();
            let mut state = vec![crate::robot_state(&scene)];
            let mut action = Some(first_action);
            let mut err = None;
            let clip = clip_from(&start, LABEL_GRID, |push| {
                while let Some(a) = action {
                    if let Err(e) = scene.step(&a) {
                        err = Some(e);
                        return;
                    }
                    push(&scene);
                    state.push(crate::robot_state(&scene));
                    action = agent.act_on(&scene);
                    if action.is_none() || agent.current_primitive() != Some(primitive) {
                        break;
                    }
                }
            })?;
            if let Some(e) = err {
                return Err(e.into());
            }
            pending = action;
            out.push(PlayClip {
                clip,
                primitive,
                state,
            });
        }
    }
    Ok(out)
}

/// `n` human videos, cycling over tasks and OOD variants (the two-step `both` variant of
/// reveal_block among them).
pub fn human_videos(n: usize, seed: u64) -> Result<Vec<HumanVideo>, GenError> {
    human_videos_in("split-eval", n, seed)
}

/// [`human_videos`] with the episode seeds drawn from the named stream (so that different
/// evaluations use different videos).
pub fn human_videos_in(stream: &str, n: usize, seed: u64) -> Result<Vec<HumanVideo>, GenError> {
    let mut out = Vec::new();
    for i in 0..n {
        let task = TaskId::ALL[i % TaskId::ALL.len()];
        let variants = task.task().variants();
        let spec = EpisodeSpec {
            task,
            start: Start::Ood(variants[(i / TaskId::ALL.len()) % variants.len()].to_string()),
            seed: training_seed(seed, stream, task, i as u64),
        };
        let mut ep = Episode::build(&spec, Embodiment::Human)?;
        let first = ep.scene.clone();
        let mut human = ScriptedAgent::human_for(&spec);
        let opts = RunOptions {
            stop_on_success: false,
            max_steps: None,
        };
        let mut result = None;
        let mut scenes = vec![first.clone()];
        let clip = clip_from(&first, GRID, |push| {
            result = Some(run_episode(&mut ep, &mut human, opts, |e, _| {
                push(&e.scene);
                scenes.push(e.scene.clone());
            }));
        })?;
        let Some(result) = result else {
            return Err(GenError::Invalid("human episode did not run".into()));
        };
        let result = result?;
        let actions = result
            .primitives
            .iter()
            .filter(|o| o.feasible.is_ok() && !o.moved.is_empty())
            .count();
        out.push(HumanVideo {
            clip,
            scenes,
            actions,
        });
    }
    Ok(out)
}

/// A label in world units: class and `[start x, start y, end x, end y, angle]` (metres,
/// radians; for pick-place the angle is the object's turn, not its final heading).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct WorldLabel {
    pub class: PrimitiveClass,
    pub params: [f32; 5],
}

/// Label a play clip from the end-effector log alone: the interaction is where the gripper is
/// closed or pressed; closed (and raised) is pick-place; pressed is rotate when the gripper
/// turned more than 0.25 rad while travelling less than 1 cm, push-pull otherwise.
pub fn label_from_log(state: &[[f32; 5]]) -> Option<WorldLabel> {
    let engaged: Vec<usize> = (0..state.len())
        .filter(|&i| state[i][3] > 0.5 || state[i][4] > 0.5)
        .collect();
    let (&a, &b) = (engaged.first()?, engaged.last()?);
    let (s, e) = (state[a], state[b]);
    let pressed = engaged.iter().filter(|&&i| state[i][4] > 0.5).count();
    let travel = (e[0] - s[0]).hypot(e[1] - s[1]);
    let turn = reset_sim::geometry::wrap_angle(e[2] - s[2]);
    let class = if pressed * 2 < engaged.len() {
        PrimitiveClass::PickPlace
    } else if turn.abs() > 0.25 && travel < 0.01 {
        PrimitiveClass::Rotate
    } else {
        PrimitiveClass::PushPull
    };
    Some(WorldLabel {
        class,
        params: [s[0], s[1], e[0], e[1], turn],
    })
}

/// How the simulated robot's gripper looks through `camera`, from the renderer's drawing
/// constants: where its fingers stand open, pressing, and holding the narrowest and the widest
/// graspable object (the thresholds sit half-way between).
pub fn sim_gripper_look(camera: &Camera) -> GripperLook {
    use reset_render::{
        GRIPPER_FINGER_HALF, GRIPPER_FINGER_RGB, GRIPPER_GRASP_CLEARANCE,
        GRIPPER_MAX_HOLD_HALF_WIDTH, GRIPPER_OPEN_OFFSET, GRIPPER_PRESS_OFFSET,
    };
    let (held_min, held_max) = ObjectKind::ALL
        .iter()
        .map(|k| k.spec())
        .filter(|s| s.graspable)
        .map(|s| {
            s.shape.half_extents().1.min(GRIPPER_MAX_HOLD_HALF_WIDTH) + GRIPPER_GRASP_CLEARANCE
        })
        .fold((f32::INFINITY, 0.0f32), |(lo, hi), o| {
            (lo.min(o), hi.max(o))
        });
    let px = camera.scale().0;
    // Centre-to-centre separation of the two fingers at finger offset `o`.
    let sep = |o: f32| 2.0 * o * px;
    // A holding gripper rises to the lift height as it carries the object off, nearer the
    // lens: there its fingers look wider apart (and larger) than the same offset at the table.
    let up = Camera::magnification(reset_sim::scene::LIFT_HEIGHT);
    let held_max = held_max * up;
    GripperLook {
        finger_rgb: GRIPPER_FINGER_RGB,
        // Loose: H.264 keeps chroma at half resolution, which smears the colour of fingers
        // three pixels wide by 30–40 levels; rendered frames pass at 12, decoded ones need
        // 40 (measured on the benchmark's play video; at 60 the carrot's orange joins in).
        tolerance: 40,
        finger_area_px: 4.0 * GRIPPER_FINGER_HALF[0] * GRIPPER_FINGER_HALF[1] * px * px,
        open_min_separation_px: (sep(GRIPPER_OPEN_OFFSET) + sep(held_max)) / 2.0,
        press_max_separation_px: (sep(GRIPPER_PRESS_OFFSET) + sep(held_min)) / 2.0,
        max_separation_px: sep(GRIPPER_OPEN_OFFSET) + 6.0,
    }
}

/// How far (pixels) a holding gripper's centre must move from where it closed to be read as
/// raised: more than the centroid's jitter on coded video, less than one step of a carry.
const RAISE_SHOWS_PX: f32 = 1.0;

/// The end-effector log a video shows: per frame in which the gripper is seen (its index
/// and a row `[x, y, θ, closed, pressed]` as the recorded log has them), read by
/// [`reset_tracks::gripper`]: the gripper's centre through the camera model, its heading from
/// the fingers' axis (unwrapped from frame to frame: the fingers look the same after a half
/// turn), holding or pressing from how close the fingers are. A grip that shows in one reading
/// only is taken for its neighbours'. `frames` are `camera`-sized RGB.
pub fn gripper_log(
    frames: &[&[u8]],
    camera: &Camera,
    look: &GripperLook,
) -> Result<Vec<(usize, [f32; 5])>, TrackError> {
    let (w, h) = (camera.width as usize, camera.height as usize);
    let mut readings = Vec::with_capacity(frames.len());
    for (i, f) in frames.iter().enumerate() {
        if let Some(r) = read_gripper(f, w, h, look)? {
            readings.push((i, r));
        }
    }
    // A grip lasts several frames (the gripper settles after closing): a one-frame change
    // between readings that agree is a misreading (lossy video blurs the thin fingers).
    let grips: Vec<GripState> = (0..readings.len())
        .map(|i| match (i.checked_sub(1), readings.get(i + 1)) {
            (Some(p), Some(n)) if readings[p].1.grip == n.1.grip => n.1.grip,
            _ => readings[i].1.grip,
        })
        .collect();
    let mut log = Vec::with_capacity(readings.len());
    let mut last_heading: Option<f32> = None;
    // A holding gripper closes at the table, rises to the lift height as it carries the object
    // off and comes down to the table to set it down (`reset_sim::scene::Hold::Holding`), so
    // it is seen nearer the lens between: after it has moved from where it closed and before
    // the last reading of the grip.
    let mut grip_began: Option<[f32; 2]> = None;
    let mut moved_off = false;
    for (k, ((i, r), &grip)) in readings.iter().zip(&grips).enumerate() {
        if grip != GripState::Holding {
            grip_began = None;
            moved_off = false;
        } else if let Some(c) = grip_began {
            moved_off |= (r.centre[0] - c[0]).hypot(r.centre[1] - c[1]) > RAISE_SHOWS_PX;
        } else {
            grip_began = Some(r.centre);
        }
        let grip_goes_on = grips.get(k + 1) == Some(&GripState::Holding);
        let z = if moved_off && grip_goes_on {
            reset_sim::scene::LIFT_HEIGHT
        } else {
            0.0
        };
        let (x, y) = camera.pixel_to_world_at(r.centre[0], r.centre[1], z);
        // The fingers' axis is the gripper's y axis; image v runs against world y.
        let mut heading = -r.axis - std::f32::consts::FRAC_PI_2;
        if let Some(prev) = last_heading {
            // Within a quarter turn of the previous reading: the nearer of the two headings.
            let pi = std::f32::consts::PI;
            heading = prev + reset_sim::geometry::wrap_angle(heading - prev);
            while heading - prev > pi / 2.0 {
                heading -= pi;
            }
            while heading - prev < -pi / 2.0 {
                heading += pi;
            }
        }
        last_heading = Some(heading);
        log.push((
            *i,
            [
                x,
                y,
                heading,
                f32::from(grip == GripState::Holding),
                f32::from(grip == GripState::Pressing),
            ],
        ));
    }
    Ok(log)
}

/// Label a play clip from its frames alone: its [`gripper_log`] labelled as an end-effector
/// log ([`label_from_log`]). Frames where no gripper shows are left out.
pub fn label_from_frames(
    frames: &[&[u8]],
    camera: &Camera,
    look: &GripperLook,
) -> Result<Option<WorldLabel>, TrackError> {
    let mut log = gripper_log(frames, camera, look)?;
    // A clip holds one primitive, but its first frame may still show the previous one letting
    // go (the fingers opening from a press read as holding for a frame): only the longest run
    // of engaged readings (gaps of up to two unread frames bridged) is the primitive.
    let runs = engaged_runs(&log);
    if let Some(keep) = runs.iter().max_by_key(|r| r.len()).cloned() {
        for (j, (_, row)) in log.iter_mut().enumerate() {
            if !keep.contains(&j) {
                row[3] = 0.0;
                row[4] = 0.0;
            }
        }
    }
    let rows: Vec<[f32; 5]> = log.into_iter().map(|(_, row)| row).collect();
    Ok(label_from_log(&rows))
}

/// Runs of engaged (holding or pressing) entries of a [`gripper_log`], as ranges of its
/// entries; frames up to three apart join a run (two unread frames between).
fn engaged_runs(log: &[(usize, [f32; 5])]) -> Vec<Range<usize>> {
    let engaged = |row: &[f32; 5]| row[3] > 0.5 || row[4] > 0.5;
    let mut runs: Vec<Range<usize>> = Vec::new();
    for (j, (f, row)) in log.iter().enumerate() {
        if !engaged(row) {
            continue;
        }
        match runs.last_mut() {
            Some(r) if f - log[r.end - 1].0 <= 3 && r.end == j => r.end = j + 1,
            _ => runs.push(j..j + 1),
        }
    }
    runs
}

/// One primitive found in play video.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct VideoPrimitive {
    /// Its frames: from where the previous one let go (or the video's start) to the frame after
    /// this one lets go.
    pub frames: Range<usize>,
    /// Its label.
    pub label: WorldLabel,
}

/// Cut play video (no log) into its primitives and label each: a primitive is a run of frames
/// in which the [`gripper_log`] holds or presses (gaps of up to two unread frames bridged).
pub fn label_play_video(
    frames: &[&[u8]],
    camera: &Camera,
    look: &GripperLook,
) -> Result<Vec<VideoPrimitive>, TrackError> {
    let log = gripper_log(frames, camera, look)?;
    let runs = engaged_runs(&log);
    let mut out = Vec::with_capacity(runs.len());
    let mut from = 0;
    for r in runs {
        let last = log[r.end - 1].0;
        let to = (last + 2).min(frames.len());
        let rows: Vec<[f32; 5]> = log
            .iter()
            .filter(|(f, _)| (from..to).contains(f))
            .map(|(_, row)| *row)
            .collect();
        if let Some(label) = label_from_log(&rows) {
            out.push(VideoPrimitive {
                frames: from..to,
                label,
            });
        }
        from = last + 1;
    }
    Ok(out)
}

/// A video-only label converted to world units through the camera model.
pub fn video_label_to_world(label: &PlayLabel, camera: &Camera) -> WorldLabel {
    let (sx, sy) = camera.pixel_to_world(label.params[0], label.params[1]);
    let (ex, ey) = camera.pixel_to_world(label.params[2], label.params[3]);
    WorldLabel {
        class: match label.class {
            MotionClass::PushPull => PrimitiveClass::PushPull,
            MotionClass::PickPlace => PrimitiveClass::PickPlace,
            MotionClass::Rotate => PrimitiveClass::Rotate,
        },
        // Image y points down: a clockwise turn on screen is counter-clockwise on the table.
        params: [sx, sy, ex, ey, -label.params[4]],
    }
}

/// Position error (cm) of a label against the executed primitive: the mean of the start and
/// end errors.
fn position_error_cm(label: &WorldLabel, truth: &Primitive) -> f64 {
    let t = truth.params();
    let l = label.params;
    let d = |i: usize| ((l[i] - t[i]) as f64).hypot((l[i + 1] - t[i + 1]) as f64);
    50.0 * (d(0) + d(2))
}

/// How the play labellers did: the video-only one that reads the gripper in the frames
/// ([`label_from_frames`]), the video-only one that reads tracks ([`label_play_clip`]), and
/// the one that reads the end-effector log ([`label_from_log`]).
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct LabelEval {
    /// Video-only (gripper) labeller: fraction of clips whose class is the executed one's.
    pub play_class_acc: f64,
    /// Video-only (gripper) labeller: median position error (cm) on correctly classified clips.
    pub play_pos_err_cm: f64,
    /// Video-only (gripper) labeller: median turn error (degrees) on correct rotations.
    pub play_rot_err_deg: f64,
    /// The same three for the labeller that reads the tracker's tracks.
    pub track_play_class_acc: f64,
    /// See `track_play_class_acc`.
    pub track_play_pos_err_cm: f64,
    /// See `track_play_class_acc`.
    pub track_play_rot_err_deg: f64,
    /// Log labeller: class accuracy.
    pub log_class_acc: f64,
    /// Log labeller: median position error (cm).
    pub log_pos_err_cm: f64,
    /// Fraction of clips where the log and the video-only (gripper) labeller give the same
    /// class.
    pub log_video_agreement: f64,
    /// Play clips scored.
    pub play_clips: usize,
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
}

/// Class accuracy, median position error and median turn error of some labels.
struct Scored {
    class_acc: f64,
    pos_err_cm: f64,
    rot_err_deg: f64,
}

fn score_labels(play: &[PlayClip], labels: &[Option<WorldLabel>]) -> Scored {
    let (mut ok, mut pos, mut rot) = (0usize, Vec::new(), Vec::new());
    for (c, l) in play.iter().zip(labels) {
        if let Some(l) = l.filter(|l| l.class == c.primitive.class()) {
            ok += 1;
            pos.push(position_error_cm(&l, &c.primitive));
            if let Primitive::Rotate { delta, .. } = c.primitive {
                rot.push(((l.params[4] - delta) as f64).abs().to_degrees());
            }
        }
    }
    Scored {
        class_acc: ok as f64 / play.len().max(1) as f64,
        pos_err_cm: median(pos),
        rot_err_deg: median(rot),
    }
}

/// Score the labellers on `play`, with the tracks some tracker produced for each clip.
pub fn evaluate_labels(play: &[PlayClip], play_tracks: &[Tracks]) -> Result<LabelEval, TrackError> {
    if play.len() != play_tracks.len() {
        return Err(TrackError::Shape(format!(
            "{} tracks for {} play clips",
            play_tracks.len(),
            play.len()
        )));
    }
    let camera = Camera::new(IMAGE_SIZE, IMAGE_SIZE);
    let cfg = LabelConfig::default();
    let look = sim_gripper_look(&camera);
    let mut by_frames = Vec::with_capacity(play.len());
    let mut by_tracks = Vec::with_capacity(play.len());
    let mut by_log = Vec::with_capacity(play.len());
    for (c, tracks) in play.iter().zip(play_tracks) {
        let frames: Vec<&[u8]> = c.clip.frames.iter().map(Vec::as_slice).collect();
        by_frames.push(label_from_frames(&frames, &camera, &look)?);
        by_tracks.push(label_play_clip(tracks, &cfg)?.map(|l| video_label_to_world(&l, &camera)));
        by_log.push(label_from_log(&c.state));
    }
    let agree = by_frames
        .iter()
        .zip(&by_log)
        .filter(|(v, l)| matches!((v, l), (Some(v), Some(l)) if v.class == l.class))
        .count();
    let (frames, tracks, log) = (
        score_labels(play, &by_frames),
        score_labels(play, &by_tracks),
        score_labels(play, &by_log),
    );
    Ok(LabelEval {
        play_class_acc: frames.class_acc,
        play_pos_err_cm: frames.pos_err_cm,
        play_rot_err_deg: frames.rot_err_deg,
        track_play_class_acc: tracks.class_acc,
        track_play_pos_err_cm: tracks.pos_err_cm,
        track_play_rot_err_deg: tracks.rot_err_deg,
        log_class_acc: log.class_acc,
        log_pos_err_cm: log.pos_err_cm,
        log_video_agreement: agree as f64 / play.len().max(1) as f64,
        play_clips: play.len(),
    })
}

/// Query grid of the motion splitter: denser than the networks' 20×20 so that thin objects
/// (a screwdriver, a banana) that fall between the grid's points still show their motion.
pub const SPLIT_GRID: usize = 40;

/// How the motion splitters did on human videos: the frame splitter
/// ([`reset_tracks::frame_split`], the one the pipeline uses on video) and the track splitter
/// ([`split_retracking`]) on the tracker's tracks.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct SplitEval {
    /// Fraction of human videos the frame splitter split into the right number of actions.
    pub split_count_acc: f64,
    /// Videos it split into more actions than the human did.
    pub split_over: usize,
    /// Videos it split into fewer.
    pub split_under: usize,
    /// The same fraction for the track splitter on the tracker's tracks.
    pub track_split_count_acc: f64,
    /// Videos the track splitter split into too many (e.g. table points a tracker let the
    /// passing hand drag, taken for an action).
    pub track_split_over: usize,
    /// Videos it split into too few (e.g. the tracker lost the moved object's points).
    pub track_split_under: usize,
    /// Human videos scored.
    pub human_videos: usize,
}

/// Over / right / under counts of found action counts against the true ones.
fn count_agreement(found_and_true: impl Iterator<Item = (usize, usize)>) -> [usize; 3] {
    let mut out = [0; 3];
    for (found, truth) in found_and_true {
        out[match found.cmp(&truth) {
            std::cmp::Ordering::Greater => 0,
            std::cmp::Ordering::Equal => 1,
            std::cmp::Ordering::Less => 2,
        }] += 1;
    }
    out
}

/// Split every human video from its frames ([`split_by_frames`]) and by re-tracking
/// ([`split_retracking`]) with `track_from(video, start)` (queried on a [`SPLIT_GRID`]² grid),
/// and compare the numbers of actions with what the human did.
pub fn evaluate_split(
    human: &[HumanVideo],
    mut track_from: impl FnMut(&HumanVideo, usize) -> Result<Tracks, TrackError>,
) -> Result<SplitEval, TrackError> {
    let mut by_tracks = Vec::with_capacity(human.len());
    let mut by_frames = Vec::with_capacity(human.len());
    for h in human {
        let parts = split_retracking(h.clip.frames.len(), &SplitConfig::default(), |s| {
            track_from(h, s)
        })?;
        by_tracks.push((parts.len(), h.actions));
        let frames: Vec<&[u8]> = h.clip.frames.iter().map(Vec::as_slice).collect();
        let size = IMAGE_SIZE as usize;
        let parts = split_by_frames(&frames, size, size, &FrameSplitConfig::default())?;
        by_frames.push((parts.len(), h.actions));
    }
    let n = human.len().max(1) as f64;
    let [over, ok, under] = count_agreement(by_frames.into_iter());
    let [t_over, t_ok, t_under] = count_agreement(by_tracks.into_iter());
    Ok(SplitEval {
        split_count_acc: ok as f64 / n,
        split_over: over,
        split_under: under,
        track_split_count_acc: t_ok as f64 / n,
        track_split_over: t_over,
        track_split_under: t_under,
        human_videos: human.len(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn play_clips_hold_one_primitive_each_and_the_log_labeller_reads_them() {
        let clips = play_clips(2, 11).unwrap();
        assert!(clips.len() >= 4, "{}", clips.len());
        for c in &clips {
            assert_eq!(c.state.len(), c.clip.frames.len());
            assert_eq!(c.clip.truth.frames(), c.clip.frames.len());
        }
        let truth: Vec<Tracks> = clips.iter().map(|c| c.clip.truth.clone()).collect();
        let e = evaluate_labels(&clips, &truth).unwrap();
        // The log labeller sees the gripper exactly: it must be right on these clips.
        assert_eq!(e.log_class_acc, 1.0, "{e:?}");
        assert!(e.log_pos_err_cm < 1.0, "{e:?}");
    }

    #[test]
    fn the_gripper_labeller_reads_what_the_log_says() {
        let camera = Camera::new(IMAGE_SIZE, IMAGE_SIZE);
        let look = sim_gripper_look(&camera);
        let clips = play_clips(3, 11).unwrap();
        assert!(clips.len() >= 6);
        let (mut labelled, mut misread) = (0, Vec::new());
        for c in &clips {
            let frames: Vec<&[u8]> = c.clip.frames.iter().map(Vec::as_slice).collect();
            let video = label_from_frames(&frames, &camera, &look).unwrap();
            let log = label_from_log(&c.state);
            if video.map(|v| v.class) != log.map(|l| l.class) {
                misread.push((c.primitive, video, log));
                continue;
            }
            if let (Some(v), Some(l)) = (video, log) {
                labelled += 1;
                for i in 0..4 {
                    assert!(
                        (v.params[i] - l.params[i]).abs() < 0.005,
                        "{v:?} against {l:?} ({:?})",
                        c.primitive
                    );
                }
            }
        }
        assert!(labelled >= 5, "{labelled} clips labelled");
        // One of these nine is known to be misread: a turn pressed on the middle of a carrot,
        // whose orange lies within the fingers' colour tolerance (40, which H.264 needs), so
        // the fingers' blobs take in carrot pixels, are mostly rejected, and where read stand
        // apart as if holding. Over 540 clips (`reset-il track eval --play-scenes 60`, seeds
        // 0–2) the reader gets 539 right. The second clip starts on the frame in which the
        // previous turn lets go, read as holding: only the longest engaged run counts.
        assert!(misread.len() <= 1, "misread: {misread:?}");
        // Frames without the gripper give no label.
        let blank = vec![128u8; (IMAGE_SIZE * IMAGE_SIZE * 3) as usize];
        assert_eq!(
            label_from_frames(&[&blank, &blank, &blank], &camera, &look).unwrap(),
            None
        );
        // The thresholds sit between open, holding and pressing.
        assert!(look.press_max_separation_px < look.open_min_separation_px);
        let px = camera.scale().0;
        assert!(look.open_min_separation_px < 2.0 * reset_render::GRIPPER_OPEN_OFFSET * px);
        assert!(look.press_max_separation_px > 2.0 * reset_render::GRIPPER_PRESS_OFFSET * px);
    }

    #[test]
    fn play_video_is_cut_into_the_primitives_the_robot_ran() {
        // One scene's clips, back to back, are the video of its primitives in turn.
        let camera = Camera::new(IMAGE_SIZE, IMAGE_SIZE);
        let look = sim_gripper_look(&camera);
        let clips = play_clips(1, 4).unwrap();
        let frames: Vec<&[u8]> = clips
            .iter()
            .flat_map(|c| c.clip.frames.iter().map(Vec::as_slice))
            .collect();
        let found = label_play_video(&frames, &camera, &look).unwrap();
        let expected: Vec<PrimitiveClass> = clips
            .iter()
            .filter_map(|c| label_from_log(&c.state))
            .map(|l| l.class)
            .collect();
        assert!(!expected.is_empty());
        let classes: Vec<PrimitiveClass> = found.iter().map(|v| v.label.class).collect();
        assert_eq!(classes, expected, "{found:?}");
        // The cuts follow each other through the video.
        assert!(found.windows(2).all(|w| w[0].frames.end <= w[1].frames.end));
        assert!(found.iter().all(|v| v.frames.end <= frames.len()));
    }

    #[test]
    fn log_labeller_on_hand_made_logs() {
        // Closed from frame 1 to 3 while travelling: pick-place from (0, 0) to (0.1, 0).
        let log = [
            [0.0, 0.0, 0.0, 0.0, 0.0],
            [0.0, 0.0, 0.0, 1.0, 0.0],
            [0.05, 0.0, 0.0, 1.0, 0.0],
            [0.1, 0.0, 0.0, 1.0, 0.0],
            [0.1, 0.0, 0.0, 0.0, 0.0],
        ];
        let l = label_from_log(&log).unwrap();
        assert_eq!(l.class, PrimitiveClass::PickPlace);
        assert_eq!(l.params[..4], [0.0, 0.0, 0.1, 0.0]);
        // Pressed and turning in place: rotate by 0.8 rad.
        let log = [[0.1, 0.1, 0.0, 0.0, 1.0], [0.1, 0.1, 0.8, 0.0, 1.0]];
        let l = label_from_log(&log).unwrap();
        assert_eq!(l.class, PrimitiveClass::Rotate);
        assert!((l.params[4] - 0.8).abs() < 1e-6);
        // Pressed and travelling: push-pull.
        let log = [[0.1, 0.1, 0.0, 0.0, 1.0], [0.2, 0.1, 0.0, 0.0, 1.0]];
        assert_eq!(
            label_from_log(&log).unwrap().class,
            PrimitiveClass::PushPull
        );
        // Never engaged: nothing to label.
        assert_eq!(label_from_log(&[[0.0; 5]; 3]), None);
    }
}
