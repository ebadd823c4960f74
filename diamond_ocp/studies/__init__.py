"""Studies built from many solves: the benchmark and its peers, sweeps over tasks or designs
and where they run, and the analyses behind the notebooks."""
