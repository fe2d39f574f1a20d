"""The device layer, by feature: skinning, vectors, blend shapes, Delta Mush, capture weights; each
feature's kernels beside the functions that launch them. Importing a feature module imports Warp."""
