"""The pipeline's stages, each a module (a package for synth) that a command runs: match → graph (its hubs) →
snap (its cuts and foot plants) → synth → view. The package face, :mod:`stmcl`, exports their API functions by
the same names; the modules live here so that no function shadows one."""
