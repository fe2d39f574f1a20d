"""Simulation to skin: a point sequence decomposed into rigid bones and sparse weights (SSDR, as Dem
Bones does): the kernels (:mod:`.bones`) and the solve that runs them (:mod:`.solve`)."""
