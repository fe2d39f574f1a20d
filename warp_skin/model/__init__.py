"""The model: captures, rigs, transforms, blend shapes and the checks of user numbers; plain numpy, no Warp."""
