"""The front door: :class:`Deformer`, and the one-shot :func:`deform`, :func:`deform_normals`,
:func:`deform_vectors`.

A Deformer checks its inputs, converts numpy to Warp and back, and calls the launch functions of
:mod:`warp_skin.device.skinning`, :mod:`~warp_skin.device.vectors`, :mod:`~warp_skin.device.shapes` and
:mod:`~warp_skin.device.mush` with every per-call fact as an argument. It keeps no per-call state on
itself: a call's device data is the calling thread's :class:`~warp_skin.device.skinning.PoseData` for its
pose count (made once) and its launch cache, and each call returns a fresh array unless the caller passes
``out=``, so one Deformer can be called from several threads at once.

numpy in gives numpy out; a Warp array in gives a Warp array out, on its device, without a host copy.
"""

import threading
from collections.abc import Mapping, Sequence
from typing import NamedTuple

import numpy as np

from .. import _runtime
from ..errors import RigError, ShapeError, UsageError
from ..model.capture import Capture
from ..model.checks import finite_array
from . import skinning
from .launching import CpuPool, LaunchCache, default_threads
from .options import METHODS, method_code
from .shapes import apply_shapes, put_shapes
from .vectors import VectorSet, put_vectors, skin_points_and_normals, skin_quaternions, skin_vectors

__all__ = ["METHODS", "Deformer", "deform", "deform_normals", "deform_vectors"]


def _single_pose(xforms) -> bool:
    """Whether xforms hold one pose (results without a pose axis) rather than a (P, R) batch."""
    if _runtime.is_warp_array(xforms):
        return xforms.ndim == 1
    return isinstance(xforms, Mapping) or np.ndim(xforms) == 3


def _host_view(host: np.ndarray, dtype, pose_count: int, items: int):
    """A Warp CPU array over a C-contiguous float32 numpy array's memory (the caller keeps ``host`` alive)."""
    wp = _runtime.init_warp()
    return wp.array(ptr=host.ctypes.data, dtype=dtype, shape=(pose_count, items), device="cpu", copy=False)


class _Output(NamedTuple):
    """A call's output: ``array``, the Warp array its kernel writes; ``host``, the numpy array the call
    returns (the same memory on the CPU, filled from ``array`` on a device) or None; ``fetch``: the call
    returns ``array.numpy()`` (a fresh differentiable array for numpy input)."""

    array: object
    host: np.ndarray | None
    fetch: bool = False


class Deformer:
    """Deforms one skin mesh by its capture, many times, with the capture uploaded once.

    Args:
        capture: the capture of the mesh.
        rest_points: shape [point_count, 3]; numpy, or a Warp ``vec3`` array (whose device is used and
            whose gradient, with ``requires_grad``, is filled by ``wp.Tape.backward``).
        device: Warp device for numpy input; None means Warp's default device.
        threads: CPU point chunks run concurrently (default: the cores this process may use).
        requires_grad: make the uploaded weights and rest points differentiable (``deformer.weights.grad``).
        blend: shape [point_count], 0 = linear ... 1 = dual quaternion, for ``method="blend"``; or the
            name of a per-point attribute kept in ``capture.extra``.
        storage: how indices and weights are kept on the device (:func:`warp_skin.device.options.capture_storage`):
            ``"auto"`` (default, lossless: uint8/uint16 indices, float32 weights), ``"full"`` (int32 and
            float32), or the compact lossy ``"unorm16"`` / ``"float16"`` weights, with a stated bound.
            ``requires_grad`` always keeps ``"full"``.
        shapes: a :class:`~warp_skin.BlendShapes` of this mesh, applied before skinning when a call
            passes ``shape_weights``.
        faces: shape [face_count, 3], the mesh's triangles: needed by Delta Mush (:meth:`deform_delta_mush`).

    Attributes:
        model: the :class:`~warp_skin.device.skinning.SkinModel` on the device.
        staged_matrices: None (default): the faster kernel for each call's layout, as measured on an
            H100 (:func:`warp_skin.device.skinning.prefer_staged`): on CUDA the staged kernel for many poses and
            for scattered influences, the gather kernel for one pose of a mesh-ordered skin; always the
            gather kernel on the CPU. False: the gather kernel (each thread reads its blend matrices from
            global memory, one launch per pose). True: the staged kernel wherever it can run (linear
            blending, no tape, up to 512 regions): each block stages its matrices in shared memory and
            deforms up to 16 poses a block (on the CPU far slower, there for tests).
        one_pass_normals: None (default): the faster route for points and normals on this device
            (:meth:`deform_with_normals`): the one-pass kernel on the CPU, the points kernel and then the
            normals kernel on CUDA, as measured (``benchmarks/bench_compute.py``). True or False force one.
        scattered: whether the capture's influences are scattered (more than
            :data:`~warp_skin.device.skinning.SCATTERED_REGIONS_PER_WARP` regions per 32 consecutive points);
            measured once, on CUDA only.

    A Deformer owns its CPU worker threads: ``close()``, a ``with`` block or garbage collection ends them.
    """

    def __init__(
        self,
        capture: Capture,
        rest_points,
        *,
        device=None,
        threads: int | None = None,
        requires_grad: bool = False,
        blend=None,
        storage: str = "auto",
        shapes=None,
        faces=None,
    ):
        if not isinstance(capture, Capture):
            raise UsageError(f"capture: expected a warp_skin.Capture, got {type(capture).__name__}")
        if threads is not None and (isinstance(threads, bool) or not isinstance(threads, int) or threads < 1):
            raise UsageError(f"threads: {threads!r} (a whole number, at least 1)")
        self.capture = capture
        # A capture of no region moves nothing: on the device it gets one identity region no point uses.
        device_capture = capture if capture.region_count else _one_unused_region(capture)
        self.model = skinning.put_capture(
            device_capture, rest_points, device=device, requires_grad=requires_grad, storage=storage
        )
        self.device = self.model.device
        self.requires_grad = bool(requires_grad)
        self.threads = threads or default_threads()
        self.blend = self._upload_blend(blend) if blend is not None else None
        self.shapes = self._check_shapes(shapes)
        # The blend shapes' device tables belong to this Deformer (made once here), not to the host model.
        self._shape_tables = None if self.shapes is None else put_shapes(self.shapes, self.device)
        self.faces = None if faces is None else np.asarray(faces, dtype=np.int64).reshape(-1, 3)
        self._mush = None
        self.staged_matrices: bool | None = None
        self.one_pass_normals: bool | None = None
        self.scattered = False
        if self.device.is_cuda:
            self.scattered = skinning.regions_per_warp(capture.indices) > skinning.SCATTERED_REGIONS_PER_WARP
        self._local = threading.local()
        self._pool = CpuPool(self.threads) if self.device.is_cpu and self.threads > 1 else None
        if self._pool is not None:
            self._pool.close_with(self)
        self._warp_points = _runtime.is_warp_array(rest_points)

    # --- the model's arrays -----------------------------------------------------------------------
    @property
    def rest_points(self):
        """shape [point_count], Warp vec3, on the device."""
        return self.model.rest_points

    @property
    def weights(self):
        """shape [point_count, K], Warp, in the storage's weight type (float32 with ``requires_grad``:
        ``weights.grad`` after a tape)."""
        return self.model.weights

    @property
    def indices(self):
        """shape [point_count, K], Warp, in the storage's index type (int32, uint16 or uint8)."""
        return self.model.indices

    @property
    def storage(self) -> tuple[str, str]:
        """(index type, weight type) of the capture on the device."""
        return self.model.storage

    @property
    def point_count(self) -> int:
        return self.model.point_count

    @property
    def region_count(self) -> int:
        return self.model.region_count

    @property
    def influence_count(self) -> int:
        return self.model.influence_count

    # --- lifetime ---------------------------------------------------------------------------------
    def close(self) -> None:
        """End the CPU worker threads (a later call starts them again)."""
        if self._pool is not None:
            self._pool.close()

    def __enter__(self) -> "Deformer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _thread_data(self, pose_count: int) -> tuple[LaunchCache, skinning.PoseData]:
        """The calling thread's launch cache and its pose data for ``pose_count`` poses (never another
        thread's), made on first use."""
        local = self._local
        if not hasattr(local, "cache"):
            local.cache, local.poses = LaunchCache(), {}
        data = local.poses.get(pose_count)
        if data is None:
            data = local.poses[pose_count] = skinning.make_pose_data(self.model, pose_count)
        return local.cache, data

    # --- inputs -----------------------------------------------------------------------------------
    def _check_shapes(self, shapes):
        from ..model.shapes import BlendShapes

        if shapes is None:
            return None
        if not isinstance(shapes, BlendShapes):
            raise UsageError(f"shapes: expected warp_skin.BlendShapes, got {type(shapes).__name__}")
        if shapes.point_count != self.point_count:
            raise ShapeError(
                f"shapes: blend shapes for {shapes.point_count} points, but the capture has {self.point_count}"
            )
        return shapes

    def _shaped(self, shape_weights, data: skinning.PoseData, normals=None):
        """Each pose's rest points (or normals, given a Warp vec3 array of them) with the blend shapes
        applied: shape [pose_count, point_count] Warp vec3; None without ``shape_weights``."""
        if shape_weights is None:
            return None
        if self.shapes is None:
            raise UsageError("shape_weights: the deformer has no blend shapes (Deformer(..., shapes=...))")
        wp = _runtime.init_warp()
        pose_count = data.pose_count
        if _runtime.is_warp_array(shape_weights):
            weights = shape_weights.reshape((1, -1)) if shape_weights.ndim == 1 else shape_weights
            if weights.dtype != wp.float32 or weights.shape[1] != self.shapes.shape_count:
                raise ShapeError(
                    f"shape_weights: a Warp array must be float32 of shape ({self.shapes.shape_count},) or "
                    f"({pose_count}, {self.shapes.shape_count}), got {weights.dtype.__name__} {shape_weights.shape}"
                )
            if weights.shape[0] != pose_count:
                raise ShapeError(f"shape_weights: one row of weights for {pose_count} poses (pass one a pose)")
        else:
            host = self.shapes.resolve_weights(shape_weights, pose_count)
            weights = wp.array(host, dtype=wp.float32, device=self.device)
        base = self.model.rest_points if normals is None else normals
        purpose = skinning.Scratch.SHAPED_POINTS if normals is None else skinning.Scratch.SHAPED_NORMALS
        shaped = data.buffer(purpose, int(base.shape[0]), wp.vec3)
        tables = self._shape_tables
        target_weights = data.buffer(skinning.Scratch.TARGET_WEIGHTS, tables.target_count, wp.float32)
        apply_shapes(tables, weights, base, shaped, normals=normals is not None, target_weights=target_weights)
        return shaped

    def _upload_blend(self, blend):
        wp = _runtime.init_warp()
        if isinstance(blend, str):
            if blend not in self.capture.extra:
                raise UsageError(f"blend: the capture has no point attribute {blend!r}")
            blend = self.capture.extra[blend]
        if _runtime.is_warp_array(blend):
            if blend.dtype != wp.float32 or blend.shape != (self.point_count,):
                raise UsageError(f"blend: a Warp array must be float32 of {self.point_count} points")
            return blend
        values = finite_array("blend", blend, dtype=np.float32, error=UsageError).reshape(-1)
        if values.shape != (self.point_count,):
            raise UsageError(f"blend: {values.size} values for {self.point_count} points")
        return wp.array(values, dtype=wp.float32, device=self.device)

    def _upload_group(self, group):
        """A group as an int32 point mask on the device: a boolean mask or a list of point numbers."""
        wp = _runtime.init_warp()
        if group is None:
            return None
        if _runtime.is_warp_array(group):
            if group.dtype != wp.int32 or group.shape != (self.point_count,):
                raise UsageError(f"group: a Warp mask must be int32 of {self.point_count} points")
            return group
        return wp.array(self._group_mask(group), dtype=wp.int32, device=self.device)

    def _group_mask(self, group) -> np.ndarray:
        """A host group (a boolean mask or point numbers) as shape [point_count] int32, 1 = in the group."""
        values = np.asarray(group)
        if values.dtype == bool:
            if values.shape != (self.point_count,):
                raise UsageError(f"group: a mask of {values.size} values for {self.point_count} points")
            mask = values.astype(np.int32)
        else:
            if values.size and not np.issubdtype(values.dtype, np.integer):
                raise UsageError("group: expected a boolean mask or a list of point numbers")
            numbers = values.astype(np.int64).reshape(-1)
            if numbers.size and (numbers.min() < 0 or numbers.max() >= self.point_count):
                bad = numbers[(numbers < 0) | (numbers >= self.point_count)][0]
                raise UsageError(f"group: point {bad} is out of range for {self.point_count} points")
            mask = np.zeros(self.point_count, dtype=np.int32)
            mask[numbers] = 1
        return mask

    def _region_xforms(self, xforms):
        """The call's region world transforms: a Warp mat44 array [pose_count, region_count] of the
        caller's, or a numpy float64 array [pose_count, region_count, 4, 4]."""
        wp = _runtime.init_warp()
        regions = self.region_count
        if _runtime.is_warp_array(xforms):
            if xforms.dtype != wp.mat44 or xforms.ndim not in (1, 2) or xforms.shape[-1] != regions:
                raise RigError(
                    f"xforms: a Warp array must be mat44 of shape ({regions},) or (poses, {regions}), got "
                    f"{xforms.dtype.__name__} {xforms.shape}"
                )
            if str(xforms.device) != str(self.device):
                raise UsageError(f"xforms: on {xforms.device}, but the deformer runs on {self.device}")
            return xforms.reshape((1, regions)) if xforms.ndim == 1 else xforms
        array = self.capture.resolve_xforms(xforms)
        pose_count = array.shape[0] if array.ndim == 4 else 1
        if self.capture.region_count == 0:  # the one unused region of a capture of none
            array = np.tile(np.eye(4), (pose_count, 1, 1, 1))
        return array.reshape(pose_count, regions, 4, 4)

    def _set_object_xforms(self, data: skinning.PoseData, object_xform) -> None:
        """``data``'s object transforms and their inverses: its identities, or this call's, uploaded."""
        wp = _runtime.init_warp()
        if object_xform is None:
            data.object_xforms = data.object_inverses = data.identities
            return
        if _runtime.is_warp_array(object_xform):
            raise UsageError("object_xform: pass a numpy 4x4 (or one per pose); it is uploaded with its inverse")
        pose_count = data.pose_count
        matrices = finite_array("object_xform", object_xform, error=RigError)
        if matrices.shape == (4, 4):
            matrices = np.broadcast_to(matrices, (pose_count, 4, 4))
        if matrices.shape != (pose_count, 4, 4):
            raise RigError(f"object_xform: shape {matrices.shape}, expected (4, 4) or ({pose_count}, 4, 4)")
        if np.any(np.abs(np.linalg.det(matrices)) < 1e-12):
            raise RigError("object_xform: singular matrix")
        inverses = np.linalg.inv(matrices)
        data.object_xforms = wp.array(matrices.astype(np.float32), dtype=wp.mat44, device=self.device)
        data.object_inverses = wp.array(inverses.astype(np.float32), dtype=wp.mat44, device=self.device)

    def _differentiable(self, *arrays) -> bool:
        """Whether a tape may differentiate this call (then: fresh buffers, plain launches, one chunk)."""
        return (
            self.requires_grad
            or bool(self.rest_points.requires_grad)
            or any(_runtime.is_warp_array(a) and a.requires_grad for a in arrays)
        )

    def _poses(self, xforms, object_xform, method: str, differentiable: bool):
        """The call's launch cache (None under a tape) and its :class:`~warp_skin.device.skinning.PoseData`,
        its blend data formed for ``method``."""
        method_code(method)  # an unknown method fails before anything is uploaded
        wp = _runtime.init_warp()
        region_xforms = self._region_xforms(xforms)
        pose_count = int(region_xforms.shape[0])
        if differentiable:
            cache, data = None, skinning.make_pose_data(self.model, pose_count, differentiable=True)
        else:
            cache, data = self._thread_data(pose_count)
        if _runtime.is_warp_array(region_xforms):
            data.region_xforms = region_xforms
        elif differentiable:  # under a tape: a fresh array
            data.region_xforms = wp.array(region_xforms.astype(np.float32), dtype=wp.mat44, device=self.device)
        else:
            # The thread's one upload buffer for this pose count, refilled each call: no allocation, and
            # launches recorded against it stay valid.
            if data.upload_host is not None:
                data.upload_host[...] = region_xforms
            else:
                data.upload.assign(region_xforms.astype(np.float32))
            data.region_xforms = data.upload
        self._set_object_xforms(data, object_xform)
        skinning.pose_arrays(self.model, data, method=method, cache=cache)
        return cache, data

    def _blend_for(self, method: str, blend):
        if method != "blend":
            return None
        chosen = self._upload_blend(blend) if blend is not None else self.blend
        if chosen is None:
            raise UsageError('blend: method="blend" needs a per-point blend array or attribute name')
        return chosen

    def _output(
        self,
        out,
        data: skinning.PoseData,
        items: int,
        dtype,
        warp_out: bool,
        purpose: skinning.Scratch = skinning.Scratch.RESULT,
    ):
        """Where a call's kernel writes and what the call returns after it (an :class:`_Output`).

        ``out`` given: a Warp array is written in place; a numpy array is written in place on the CPU and
        filled from a device scratch buffer elsewhere. Otherwise a fresh array per call.
        """
        wp = _runtime.init_warp()
        width = dtype._length_
        pose_count, differentiable = data.pose_count, data.differentiable
        if out is not None:
            if _runtime.is_warp_array(out):
                if out.dtype != dtype or out.size != pose_count * items or str(out.device) != str(self.device):
                    raise UsageError(
                        f"out: expected a Warp {dtype.__name__} array of {pose_count * items} items on {self.device}, "
                        f"got {out.dtype.__name__} {out.shape} on {out.device}"
                    )
                if not out.is_contiguous:
                    raise UsageError("out: the Warp array must be contiguous")
                return _Output(out.reshape((pose_count, items)), None)
            if not isinstance(out, np.ndarray) or out.dtype != np.float32 or out.size != pose_count * items * width:
                raise UsageError(f"out: expected a float32 numpy array of {pose_count * items} x {width} values")
            if not out.flags.c_contiguous:
                raise UsageError("out: the numpy array must be C-contiguous")
            if self.device.is_cpu:
                return _Output(_host_view(out, dtype, pose_count, items), out)
            return _Output(data.buffer(purpose, items, dtype), out)
        if warp_out or differentiable:
            array = wp.empty((pose_count, items), dtype=dtype, device=self.device, requires_grad=differentiable)
            return _Output(array, None, fetch=not warp_out)
        host = np.empty((pose_count, items, width), dtype=np.float32)
        if self.device.is_cpu:
            return _Output(_host_view(host, dtype, pose_count, items), host)
        return _Output(data.buffer(purpose, items, dtype), host)

    @staticmethod
    def _result(output: "_Output", single: bool, out):
        """What a call returns: the Warp array, or the host array (copied from the device where needed)."""
        array, host = output.array, output.host
        if output.fetch:  # a fresh device array, to the host
            result = array.numpy()
        elif host is None:
            result = array
        else:
            if not (array.device.is_cpu and array.ptr == host.ctypes.data):
                wp = _runtime.init_warp()
                wp.copy(wp.array(host.reshape(array.shape + (-1,)), dtype=array.dtype, device="cpu", copy=False), array)
                if array.device.is_cuda:  # into page-locked memory the copy is asynchronous: done before return
                    wp.synchronize_stream(array.device.stream)
            result = host.reshape(array.shape[0], array.shape[1], -1) if out is None else host
        if out is not None:
            return out
        return result[0] if single else result

    def _staged(self, pose_count: int) -> bool:
        """Whether this call may take the staged kernel (``staged_matrices``, or the measured choice)."""
        if self.staged_matrices is not None:
            return bool(self.staged_matrices)
        return skinning.prefer_staged(self.device.is_cuda, pose_count, self.scattered)

    # --- the work ---------------------------------------------------------------------------------
    def deform(
        self,
        xforms,
        *,
        object_xform=None,
        normalize: bool = True,
        method: str = "linear",
        blend=None,
        group=None,
        out=None,
        shape_weights=None,
    ):
        """Deform the rest points by region world transforms.

        Args:
            xforms: region world transforms in ``pCaptPath`` order: shape [region_count, 4, 4], or
                [pose_count, region_count, 4, 4] for many poses at once; a mapping from ``pCaptPath`` entry
                to a 4x4; or a Warp ``mat44`` array of shape [region_count] or [pose_count, region_count].
            object_xform: the skin object's world transform (4x4, or one per pose); None is the identity.
            normalize: divide weights by their sum (Houdini's "Normalize Weights"); off keeps the residual
                weight at the rest position.
            method: ``"linear"``, ``"dual_quaternion"``, ``"blend"``, or ``"delta_mush"``: linear blending,
                then Delta Mush at its default settings (:meth:`deform_delta_mush` takes the settings).
            blend: shape [point_count] for ``method="blend"`` (overrides the deformer's own), or an
                attribute name.
            group: only these points move (a boolean mask of shape [point_count] or point numbers); the
                others are copied unchanged.
            out: where to write: a float32 numpy array of shape [point_count, 3] (or with the pose axis),
                or a Warp vec3 array on the device; reused with no allocation. Needed for CUDA graph
                capture, whose replays write the same memory.
            shape_weights: blend shape weights, applied before skinning (the deformer's ``shapes``):
                shape [shape_count] or [pose_count, shape_count], a mapping name -> weight (others 0),
                or a Warp float32 array (``requires_grad``: a tape reaches them).

        Returns:
            shape [point_count, 3] (or [pose_count, point_count, 3] for a pose axis): ``out`` if given;
            else a new numpy float32 array for numpy input, or a new Warp ``vec3`` array on the deformer's
            device for Warp input (shape [point_count] or [pose_count, point_count]).
        """
        wp = _runtime.init_warp()
        if method == "delta_mush":
            if shape_weights is not None:
                raise UsageError(
                    'method="delta_mush" does not take shape_weights (its rest offsets are of the rest mesh)'
                )
            return self.deform_delta_mush(xforms, object_xform=object_xform, normalize=normalize, group=group, out=out)
        differentiable = self._differentiable(xforms, shape_weights)
        single = _single_pose(xforms)
        cache, data = self._poses(xforms, object_xform, method, differentiable)
        shaped = self._shaped(shape_weights, data)
        warp_out = _runtime.is_warp_array(xforms) or self._warp_points
        output = self._output(out, data, self.point_count, wp.vec3, warp_out)
        array = output.array
        skinning.skin_points(
            self.model,
            data,
            array,
            method=method,
            normalize=normalize,
            point_mask=self._upload_group(group),
            blend=self._blend_for(method, blend),
            staged=self._staged(data.pose_count),
            rest_points=shaped,
            cache=cache,
            pool=self._pool,
        )
        return self._result(output, single, out)

    def deform_delta_mush(
        self,
        xforms,
        *,
        iterations: int = 10,
        step: float = 0.5,
        pinned=None,
        object_xform=None,
        normalize: bool = True,
        group=None,
        out=None,
    ):
        """Linear blending, then Delta Mush (:mod:`warp_skin.device.mush`): the posed mesh smoothed and the
        rest mesh's detail put back in the smoothed frames. Needs the deformer's ``faces``.

        Args:
            xforms, object_xform, normalize, group, out: as for :meth:`deform`.
            iterations, step: the smoothing: Laplacian steps (0..10000) and their size (0, 1]. The rest
                offsets are computed once for each setting.
            pinned: points held during smoothing that keep their linear-blend position (a boolean mask or
                point numbers).

        Returns:
            as for :meth:`deform`.
        """
        from .mush import DeltaMush, check_settings

        wp = _runtime.init_warp()
        if self.faces is None:
            raise UsageError('method="delta_mush" needs the mesh\'s faces: Deformer(..., faces=mesh.faces)')
        if self._differentiable(xforms):
            raise UsageError('method="delta_mush" is not differentiable (no tape through its smoothing)')
        iterations, step = check_settings(iterations, step)
        if self._mush is None:
            self._mush = DeltaMush(self.model.rest_points, self.faces, threads=self.threads)
        single = _single_pose(xforms)
        cache, data = self._poses(xforms, object_xform, "linear", False)
        mask = self._upload_group(group)
        skinned = data.buffer(skinning.Scratch.MUSH_LINEAR, self.point_count, wp.vec3)  # apart from the result buffer
        skinning.skin_points(
            self.model,
            data,
            skinned,
            normalize=normalize,
            point_mask=mask,
            staged=self._staged(data.pose_count),
            cache=cache,
            pool=self._pool,
        )
        # Pinned points and points outside the group (they stay at rest), from the host masks: no copy
        # back from the device unless the caller passed Warp masks.
        held = np.zeros(self.point_count, dtype=bool)
        for extra, outside in ((pinned, False), (group, True)):
            if extra is not None:
                warp_mask = _runtime.is_warp_array(extra)
                values = self._upload_group(extra).numpy() if warp_mask else self._group_mask(extra)
                held |= (values == 0) if outside else (values != 0)
        pins = wp.array(held.astype(np.int32), dtype=wp.int32, device=self.device) if held.any() else None
        pins_key = hash(np.packbits(held).tobytes()) if held.any() else None
        warp_out = _runtime.is_warp_array(xforms) or self._warp_points
        output = self._output(out, data, self.point_count, wp.vec3, warp_out)
        array = output.array
        self._mush.apply(skinned, array, iterations, step, pins, pins_key, cache=cache, pool=self._pool)
        return self._result(output, single, out)

    def put_vectors(self, vectors, vector_points=None) -> VectorSet:
        """Rest vectors (normals, directions) checked and put on this Deformer's device once, for
        :meth:`deform_vectors` to take frame after frame without checking or uploading them again.

        Args:
            vectors: shape [vector_count, 3] floats.
            vector_points: shape [vector_count], the point each belongs to (default: vector i on point i).
        """
        return self._vector_set(vectors, vector_points)

    def deform_vectors(
        self,
        vectors,
        xforms,
        *,
        kind: str = "normal",
        vector_points=None,
        object_xform=None,
        normalize: bool = True,
        method: str = "linear",
        blend=None,
        group=None,
        out=None,
        shape_weights=None,
        normals=None,
    ):
        """Deform per-point vectors: normals by the inverse transpose (renormalized), directions by the
        3x3, tangents by the 3x3 then made orthogonal to the deformed normal and unit (glTF's TANGENT).

        Args:
            vectors: shape [vector_count, 3]: one per point, or per ``vector_points`` entry; or a
                :class:`~warp_skin.device.vectors.VectorSet` from :meth:`put_vectors` (checked and
                uploaded once). Tangents may be [vector_count, 4], glTF's xyz + w (the bitangent's
                handedness, kept as it is).
            xforms: as for :meth:`deform`.
            kind: ``"normal"``, ``"vector"`` or ``"tangent"``.
            normals: for ``kind="tangent"``: shape [vector_count, 3], the same items' rest normals (with
                ``shape_weights``, their normal offsets apply too). Tangents are numpy in and out.
            vector_points: shape [vector_count], the point each vector belongs to (default: vector i to
                point i), e.g. for an OBJ's ``vn`` list.
            object_xform, normalize, method, blend, group, out: as for :meth:`deform`.
            shape_weights: as for :meth:`deform`; normals (one a point) get the shapes' normal offsets,
                renormalized, before they are deformed.

        Returns:
            shape [vector_count, 3] (or with a leading pose axis; [..., 4] for 4-wide tangents), numpy or
            Warp as for :meth:`deform`.
        """
        wp = _runtime.init_warp()
        if method == "delta_mush":
            raise UsageError(
                'method="delta_mush" moves points, not vectors: take the deformed surface\'s normals '
                "(warp_skin.device.mush.surface_normals(points, faces))"
            )
        if kind not in ("normal", "vector", "tangent"):
            raise UsageError(f"kind: {kind!r} is not 'normal', 'vector' or 'tangent'")
        if kind == "tangent":
            return self._deform_tangents(
                vectors, xforms, normals, vector_points=vector_points, object_xform=object_xform,
                normalize=normalize, method=method, blend=blend, group=group, shape_weights=shape_weights,
            )  # fmt: skip
        warp_in = _runtime.is_warp_array(vectors)
        vector_set = self._vector_set(vectors, vector_points)
        vector_array = vector_set.vectors
        vector_count = vector_set.count
        differentiable = self._differentiable(xforms, vector_array, shape_weights)
        single = _single_pose(xforms)
        cache, data = self._poses(xforms, object_xform, method, differentiable)
        with_normal_offsets = self.shapes is not None and self.shapes.has_normal_offsets
        if shape_weights is not None and kind == "normal" and with_normal_offsets:
            if not vector_set.in_point_order:
                raise UsageError("shape_weights: normal offsets need one normal a point, in point order")
            vector_array = self._shaped(shape_weights, data, normals=vector_array)
        warp_out = warp_in or _runtime.is_warp_array(xforms)
        output = self._output(out, data, vector_count, wp.vec3, warp_out)
        array = output.array
        skin_vectors(
            self.model,
            data,
            vector_array,
            vector_set.vector_points,
            array,
            kind=kind,
            method=method,
            normalize=normalize,
            point_mask=self._upload_group(group),
            blend=self._blend_for(method, blend),
            cache=cache,
            pool=self._pool,
        )
        return self._result(output, single, out)

    def _vector_set(self, vectors, vector_points, names=("vectors", "vector_points")) -> VectorSet:
        """``vectors`` as a :class:`VectorSet` on this device: a VectorSet as it is, else checked and put."""
        wp = _runtime.init_warp()
        name = names[0]
        if isinstance(vectors, VectorSet):
            if vector_points is not None:
                raise UsageError(f"{names[1]}: a VectorSet carries its own point numbers (leave {names[1]} out)")
            if str(vectors.vectors.device) != str(self.device):
                raise UsageError(f"{name}: a VectorSet on {vectors.vectors.device}, for a Deformer on {self.device}")
            return vectors
        if _runtime.is_warp_array(vectors):
            if vectors.dtype != wp.vec3 or vectors.ndim != 1:
                raise UsageError(f"{name}: a Warp array must be a 1-D vec3 array")
        else:
            vectors = finite_array(name, vectors, dtype=np.float32, shape=(None, 3), error=UsageError)
        return put_vectors(vectors, vector_points, self.point_count, self.device, names)

    def deform_with_normals(
        self,
        xforms,
        normals,
        *,
        normal_points=None,
        object_xform=None,
        normalize: bool = True,
        method: str = "linear",
        blend=None,
        group=None,
        shape_weights=None,
        out=None,
    ):
        """The deformed points and normals of the same poses: :meth:`deform` and :meth:`deform_vectors`
        (``kind="normal"``) in one call. Where ``one_pass_normals`` holds (by default on the CPU), linear
        blending of one normal a point, in point order, runs as one kernel that reads each influence's
        matrix once for both (:func:`~warp_skin.device.vectors.skin_points_normals_linear_kernel`); its
        points are bit-identical to those of :meth:`deform`'s gather kernel. Otherwise (by default on
        CUDA, where the two kernels are faster), and for other methods, other normal layouts and calls
        under a tape, the two kernels run one after the other; the normals are the same to rounding.

        Args:
            xforms, object_xform, normalize, method, blend, group, shape_weights: as for :meth:`deform`
                (with ``shape_weights``, normals get the shapes' normal offsets, as in :meth:`deform_vectors`).
            normals: shape [normal_count, 3], one a point or one a ``normal_points`` entry; or a
                :class:`~warp_skin.device.vectors.VectorSet` from :meth:`put_vectors` (put once a sequence).
            normal_points: shape [normal_count], the point each normal belongs to (default: normal i on
                point i).
            out: (points, normals) to write into, each as :meth:`deform`'s ``out``; or None.

        Returns:
            (points, normals): shape [point_count, 3] and [normal_count, 3], each with a leading pose axis
            for a pose axis; ``out`` if given, else numpy, or Warp on this device for Warp input, as for
            :meth:`deform`.
        """
        points_out, normals_out = (None, None) if out is None else out
        wp = _runtime.init_warp()
        normal_set = self._vector_set(normals, normal_points, ("normals", "normal_points"))
        options = dict(object_xform=object_xform, normalize=normalize, method=method, blend=blend, group=group)
        differentiable = self._differentiable(xforms, normal_set.vectors, shape_weights)
        one_pass = self.device.is_cpu if self.one_pass_normals is None else bool(self.one_pass_normals)
        if method != "linear" or not normal_set.in_point_order or differentiable or not one_pass:
            points = self.deform(xforms, shape_weights=shape_weights, out=points_out, **options)
            moved = self.deform_vectors(
                normal_set, xforms, kind="normal", shape_weights=shape_weights, out=normals_out, **options
            )
            return points, moved
        single = _single_pose(xforms)
        cache, data = self._poses(xforms, object_xform, method, False)
        shaped_points = self._shaped(shape_weights, data)
        rest_normals = normal_set.vectors
        if shaped_points is not None and self.shapes.has_normal_offsets:
            rest_normals = self._shaped(shape_weights, data, normals=rest_normals)
        # Each output as the two calls would give it: Warp for Warp poses, points or normals.
        warp_poses = _runtime.is_warp_array(xforms)
        points_output = self._output(points_out, data, self.point_count, wp.vec3, warp_poses or self._warp_points)
        normals_output = self._output(
            normals_out,
            data,
            self.point_count,
            wp.vec3,
            warp_poses or _runtime.is_warp_array(normals),
            skinning.Scratch.NORMALS_RESULT,
        )
        skin_points_and_normals(
            self.model,
            data,
            rest_normals,
            points_output.array,
            normals_output.array,
            normalize=normalize,
            point_mask=self._upload_group(group),
            rest_points=shaped_points,
            cache=cache,
            pool=self._pool,
        )
        return (
            self._result(points_output, single, points_out),
            self._result(normals_output, single, normals_out),
        )

    def _deform_tangents(self, tangents, xforms, normals, *, shape_weights, **options):
        """Tangents (numpy [n, 3] or [n, 4]) through the vector kernel's tangent mode; w kept."""
        wp = _runtime.init_warp()
        if _runtime.is_warp_array(tangents) or _runtime.is_warp_array(normals):
            raise UsageError('kind="tangent": pass tangents and normals as numpy arrays')
        if normals is None:
            raise UsageError('kind="tangent": needs normals= (tangents are made orthogonal to the deformed normals)')
        values = finite_array("vectors", tangents, error=UsageError)
        if values.ndim != 2 or values.shape[1] not in (3, 4):
            raise UsageError(f"vectors: tangents of shape (n, 3) or (n, 4), got {values.shape}")
        rest_normals = finite_array("normals", normals, dtype=np.float32, shape=(len(values), 3), error=UsageError)
        single = _single_pose(xforms)
        # The normals as the tangents will meet them: deformed by the caller's shapes first, if any.
        vector_points = options.pop("vector_points")
        _, data = self._poses(xforms, options["object_xform"], options["method"], False)
        normal_array = wp.array(rest_normals, dtype=wp.vec3, device=self.device)
        if shape_weights is not None and self.shapes is not None and self.shapes.has_normal_offsets:
            if len(values) != self.point_count or vector_points is not None:
                raise UsageError("shape_weights: normal offsets need one normal a point, in point order")
            normal_array = self._shaped(shape_weights, data, normals=normal_array)
        owners = np.arange(len(values)) if vector_points is None else np.asarray(vector_points, np.int64).reshape(-1)
        if owners.shape != (len(values),) or (owners.size and (owners.min() < 0 or owners.max() >= self.point_count)):
            raise UsageError("vector_points: one point number per vector, each in range")
        out = wp.empty((data.pose_count, len(values)), dtype=wp.vec3, device=self.device)
        skin_vectors(
            self.model,
            data,
            wp.array(values[:, :3].astype(np.float32), dtype=wp.vec3, device=self.device),
            wp.array(owners.astype(np.int32), dtype=wp.int32, device=self.device),
            out,
            kind="tangent",
            method=options["method"],
            normalize=options["normalize"],
            point_mask=self._upload_group(options["group"]),
            blend=self._blend_for(options["method"], options["blend"]),
            normals=normal_array,
        )
        moved = out.numpy()
        if values.shape[1] == 4:
            moved = np.concatenate([moved, np.broadcast_to(values[:, 3:], (*moved.shape[:2], 1))], axis=2)
        return moved[0].astype(np.float32) if single else moved.astype(np.float32)

    def deform_quaternions(
        self,
        quaternions,
        xforms,
        *,
        object_xform=None,
        normalize: bool = True,
        method: str = "linear",
        blend=None,
        group=None,
        out=None,
    ):
        """Rotate per-point quaternion attributes (x, y, z, w; Houdini's ``orient``) by each point's rotation.

        Args:
            quaternions: shape [point_count, 4], (x, y, z, w).
            xforms, object_xform, normalize, method, blend, group, out: as for :meth:`deform`.

        Returns:
            shape [point_count, 4] unit quaternions (or with a leading pose axis), numpy.
        """
        wp = _runtime.init_warp()
        values = finite_array(
            "quaternions", quaternions, dtype=np.float32, shape=(self.point_count, 4), error=UsageError
        )
        single = _single_pose(xforms)
        _, data = self._poses(xforms, object_xform, method, False)
        output = self._output(out, data, self.point_count, wp.quat, False)
        array = output.array
        skin_quaternions(
            self.model,
            data,
            wp.array(values, dtype=wp.quat, device=self.device),
            array,
            method=method,
            normalize=normalize,
            point_mask=self._upload_group(group),
            blend=self._blend_for(method, blend),
        )
        return self._result(output, single, out)


def _one_shot(capture: Capture, points, device, *arrays) -> Deformer:
    if not isinstance(capture, Capture):
        raise UsageError(f"capture: expected a warp_skin.Capture, got {type(capture).__name__}")
    return Deformer(capture, points, device=_runtime.resolve_device(device, points, *arrays), threads=None)


def _one_unused_region(capture: Capture) -> Capture:
    """``capture`` with one identity region that no point uses (every index stays -1)."""
    return Capture(
        indices=np.full_like(capture.indices, -1),
        weights=np.zeros_like(capture.weights),
        paths=["(no region)"],
        rest_inverse=np.eye(4)[None],
        region_shapes=np.ones((1, 4)),
    )


def deform(
    points,
    capture: Capture,
    xforms,
    *,
    object_xform=None,
    normalize: bool = True,
    method: str = "linear",
    blend=None,
    group=None,
    device=None,
    out=None,
):
    """Deform points by their capture, once (see :class:`Deformer` to deform the same mesh many times).

    Args:
        points: shape [point_count, 3], the rest points (numpy, or a Warp vec3 array).
        capture: their capture.
        xforms: region world transforms, see :meth:`Deformer.deform`.
        object_xform, normalize, method, blend, group, out: see :meth:`Deformer.deform`.
        device: Warp device for numpy input (None: Warp's default device).

    Returns:
        shape [point_count, 3] (or [pose_count, point_count, 3]); numpy for numpy input, Warp for Warp input.
    """
    with _one_shot(capture, points, device, xforms) as deformer:
        return deformer.deform(
            xforms, object_xform=object_xform, normalize=normalize, method=method, blend=blend, group=group, out=out
        )


def deform_vectors(vectors, points, capture: Capture, xforms, *, kind: str = "vector", device=None, **options):
    """Deform per-point vectors (``kind="vector"``: by the 3x3, no translation) or normals; see Deformer."""
    with _one_shot(capture, points, device, xforms, vectors) as deformer:
        return deformer.deform_vectors(vectors, xforms, kind=kind, **options)


def deform_normals(
    normals,
    capture: Capture,
    xforms,
    *,
    method: str = "linear",
    blend=None,
    object_xform=None,
    normalize: bool = True,
    group=None,
    vector_points: Sequence[int] | None = None,
    device=None,
):
    """Deform unit normals by the inverse transpose of each point's blended 3x3, renormalized.

    Args:
        normals: shape [point_count, 3] (or [vector_count, 3] with ``vector_points``).
        capture, xforms, method, blend, object_xform, normalize, group: see :meth:`Deformer.deform`.
        vector_points: the point of each normal, when there is not one normal per point.
        device: Warp device for numpy input.

    Returns:
        shape [point_count, 3] unit normals (numpy, or Warp for Warp input).
    """
    if not isinstance(capture, Capture):
        raise UsageError(f"capture: expected a warp_skin.Capture, got {type(capture).__name__}")
    # Normals need no rest positions: the blended 3x3 does not depend on them.
    placeholder = np.zeros((capture.point_count, 3), dtype=np.float32)
    with _one_shot(capture, placeholder, device, normals, xforms) as deformer:
        return deformer.deform_vectors(
            normals,
            xforms,
            kind="normal",
            vector_points=vector_points,
            object_xform=object_xform,
            normalize=normalize,
            method=method,
            blend=blend,
            group=group,
        )
