# Makes the CoTracker-output fixtures read by tests/cotracker.rs (numpy 2.x):
#   python make_fixtures.py
# pred_tracks [B=1, T=3, N=4, 2] float32 in CoTracker's convention (pixel centres at
# integers), pred_visibility [1, 3, 4] bool, as `np.savez(path, pred_tracks=...,
# pred_visibility=...)` on the outputs of CoTrackerPredictor (`.cpu().numpy()`).
import numpy as np

T, N = 3, 4
t = np.arange(T, dtype=np.float32)[:, None]
n = np.arange(N, dtype=np.float32)[None, :]
tracks = np.stack([10 * n + t + 0.25, 5 * n - t + 0.5], axis=-1)[None]  # [1, T, N, 2]
vis = np.ones((1, T, N), dtype=bool)
vis[0, 1, 2] = False
vis[0, 2, 3] = False
np.savez("cotracker_stored.npz", pred_tracks=tracks, pred_visibility=vis)
np.savez_compressed("cotracker_deflated.npz", pred_tracks=tracks, pred_visibility=vis)
np.save("pred_tracks.npy", tracks)
np.save("pred_visibility_float.npy", vis.astype(np.float32))
# Fortran order and float64: same values.
np.save("pred_tracks_f64_fortran.npy", np.asfortranarray(tracks.astype(np.float64)))
# Two videos in one batch: must be rejected.
np.savez("cotracker_batch2.npz", pred_tracks=np.concatenate([tracks, tracks]),
         pred_visibility=np.concatenate([vis, vis]))
