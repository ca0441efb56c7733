"""Synthetic driving scenes: a rule-based expert, a kinematic car and a chase-view renderer.

``generate_dataset(out_dir, n, seed)`` writes a dataset directory that
``r2dist.data.io.load_dataset`` reads; docs/data.md lists the scenario kinds
and which input cue decides each future.
"""

from r2dist.data.synthetic.generate import GENERATOR_VERSION, generate_dataset, generate_sample
from r2dist.data.synthetic.scenarios import KINDS

__all__ = ["GENERATOR_VERSION", "KINDS", "generate_dataset", "generate_sample"]
