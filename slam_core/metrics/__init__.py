"""Evaluation: trajectories (ATE, RPE, scale), maps (accuracy, completion, F1, normals),
rendering (PSNR, SSIM) and semantics (mIoU)."""
