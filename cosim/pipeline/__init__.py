"""The pipeline: the steps that chain the design stage and the master, a layer above both
(docs/layers.md). designed_fmus: the build-and-design cache of the shipped scenario's FMUs;
robust_vertices: the robust design's co-simulation at the vertices of its parameter box,
which the design stage is given as its vertex runner. Only the command line imports it."""
