//! # reset-render
//!
//! Top-down RGB rendering of `reset-sim` scenes with tiny-skia (anti-aliased, any size: 224×224
//! for trackers and encoders, 96×96 for policies), the exact pixel ↔ world camera model, and
//! PNG/GIF writing with atomic file replacement, and the rectification of a real camera's
//! frame onto that view (`rectify`).

pub mod camera;
pub mod io;
pub mod overlay;
pub mod rectify;
pub mod renderer;
pub mod texture;

pub use camera::Camera;
pub use io::{save_gif, save_png, GifFrames, RenderIoError};
pub use overlay::{draw_flow, draw_primitive, draw_tracks, score_strip};
pub use renderer::{
    contact_sheet, human_forearm, manipulator_links, robot_arm_links, seen_hand_pose,
    spread_indices, Frame, Jitter, PixelOwner, Renderer, GRIPPER_FINGER_HALF, GRIPPER_FINGER_RGB,
    GRIPPER_GRASP_CLEARANCE, GRIPPER_MAX_HOLD_HALF_WIDTH, GRIPPER_OPEN_OFFSET,
    GRIPPER_PRESS_OFFSET, ROBOT_LINK_OUTLINE, ROBOT_LINK_WIDTHS,
};
