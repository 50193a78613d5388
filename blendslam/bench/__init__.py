"""``blendslam bench``: suites of sequences x systems, run locally or on Ray, reported and compared
(docs/benchmarks.md)."""
