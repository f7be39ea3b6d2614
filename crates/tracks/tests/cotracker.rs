//! CoTracker output import from files numpy wrote (see tests/data/make_fixtures.py).

use std::path::PathBuf;

use reset_tracks::{load_cotracker_npy, load_cotracker_npz, CoTrackerImport, TrackError, Tracks};

fn data(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data")
        .join(name)
}

/// The fixture's content: x = 10 n + t + 0.25, y = 5 n - t + 0.5 (CoTracker convention),
/// plus 0.5 for pixel centres at +0.5; point 2 hidden in frame 1, point 3 in frame 2.
fn check(t: &Tracks) {
    assert_eq!((t.frames(), t.points()), (3, 4));
    for f in 0..3 {
        for n in 0..4 {
            let (p, v) = t.at(f, n);
            let want = [
                10.0 * n as f32 + f as f32 + 0.75,
                5.0 * n as f32 - f as f32 + 1.0,
            ];
            assert_eq!(p, want, "frame {f} point {n}");
            assert_eq!(
                v,
                !((f, n) == (1, 2) || (f, n) == (2, 3)),
                "frame {f} point {n}"
            );
        }
    }
}

#[test]
fn numpy_savez_stored_and_compressed() {
    check(&load_cotracker_npz(data("cotracker_stored.npz")).unwrap());
    check(&load_cotracker_npz(data("cotracker_deflated.npz")).unwrap());
}

#[test]
fn numpy_npy_files_bool_float_fortran_f64() {
    check(&load_cotracker_npy(data("pred_tracks.npy"), data("pred_visibility_float.npy")).unwrap());
    check(
        &load_cotracker_npy(
            data("pred_tracks_f64_fortran.npy"),
            data("pred_visibility_float.npy"),
        )
        .unwrap(),
    );
    // A threshold above 1 hides everything.
    let imp = CoTrackerImport {
        visibility_threshold: 1.0,
        ..CoTrackerImport::default()
    };
    let t = imp
        .load_npy(data("pred_tracks.npy"), data("pred_visibility_float.npy"))
        .unwrap();
    assert_eq!(t.visible_fraction(), 0.0);
}

#[test]
fn batch_of_two_is_rejected_clearly() {
    let e = load_cotracker_npz(data("cotracker_batch2.npz")).unwrap_err();
    assert!(matches!(e, TrackError::Format { .. }), "{e:?}");
    let m = e.to_string();
    assert!(m.contains("cotracker_batch2.npz"), "{m}");
    assert!(
        m.contains("batch size 2") && m.contains("only one video (B = 1)"),
        "{m}"
    );
}

#[test]
fn missing_and_wrong_files_are_named() {
    let e = load_cotracker_npz(data("no_such.npz")).unwrap_err();
    assert!(matches!(e, TrackError::Io { .. }), "{e:?}");
    assert!(e.to_string().contains("no_such.npz"), "{e}");
    // An .npy is not a zip; a zip is not an .npy; tracks and visibility swapped.
    let e = load_cotracker_npz(data("pred_tracks.npy"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("not a zip archive"), "{e}");
    let e = load_cotracker_npy(data("cotracker_stored.npz"), data("pred_tracks.npy"))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("cotracker_stored.npz") && e.contains("magic"),
        "{e}"
    );
    let e = load_cotracker_npy(data("pred_visibility_float.npy"), data("pred_tracks.npy"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("pred_tracks has shape [1, 3, 4]"), "{e}");
}
