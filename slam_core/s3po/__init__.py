"""S3PO-GS: scale-consistent monocular outdoor SLAM on a 3D Gaussian Splatting map (docs/s3po.md)."""
