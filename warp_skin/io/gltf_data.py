"""The bytes behind a glTF document's accessors, as three.js's GLTFLoader finds them.

- Buffers: a GLB's binary chunk (buffer 0 only), files beside the ``.gltf``, and ``data:`` URIs of any
  media type (``application/octet-stream``, ``application/gltf-buffer``, images), base64 or percent-encoded.
- ``EXT_meshopt_compression`` buffer views, decoded through the optional ``meshopt`` extra (meshoptimizer's
  codec); a view with an uncompressed fallback reads the fallback when the extra is absent.
- ``KHR_draco_mesh_compression`` primitives, decoded through the optional ``draco`` extra (DracoPy): the
  decoded attributes and indices replace the primitive's accessors; a primitive with uncompressed
  fallback accessors reads those when the extra is absent.
- ``KHR_mesh_quantization``: integer positions, normals, tangents, texture coordinates and morph deltas,
  normalized or not, decoded as the accessor says.
- ``extensionsRequired``: an extension that changes what is read and is not one of the above is refused by
  name (:data:`READ_EXTENSIONS`); extensions that touch only materials, textures, lights or metadata
  (:data:`IGNORED_EXTENSION_PREFIXES`), which nothing here reads, are let through.
"""

from __future__ import annotations

import base64
import urllib.parse
from pathlib import Path

import numpy as np

from ..errors import FileFormatError, MissingPackageError, require

__all__ = [
    "IGNORED_EXTENSION_PREFIXES",
    "READ_EXTENSIONS",
    "GltfData",
    "check_required_extensions",
    "decode_data_uri",
]

COMPONENTS = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32, 5126: np.float32}
WIDTHS = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
_NORMALIZED_SCALE = {np.int8: 127.0, np.uint8: 255.0, np.int16: 32767.0, np.uint16: 65535.0}

DRACO = "KHR_draco_mesh_compression"
MESHOPT = "EXT_meshopt_compression"
READ_EXTENSIONS = (DRACO, MESHOPT, "KHR_mesh_quantization")
"""Extensions whose data is decoded here; any other required one that can change points is refused."""
IGNORED_EXTENSION_PREFIXES = (
    "KHR_materials_",
    "KHR_texture_",
    "EXT_texture_",
    "KHR_lights_punctual",
    "EXT_lights_",
    "KHR_xmp",
)
"""Required extensions of materials, textures, lights and metadata: nothing here reads those, and none
moves a point."""


def check_required_extensions(gltf, path: Path) -> None:
    """Refuse a file that requires an extension this reader does not decode, naming it."""
    required = [name for name in (gltf.extensionsRequired or []) if isinstance(name, str)]
    unread = [
        name for name in required if name not in READ_EXTENSIONS and not name.startswith(IGNORED_EXTENSION_PREFIXES)
    ]
    if unread:
        raise FileFormatError(
            f"{path}: requires glTF extension{'s' if len(unread) > 1 else ''} {', '.join(unread)}, which warp_skin "
            f"does not read (it reads {', '.join(READ_EXTENSIONS)})"
        )


def decode_data_uri(uri: str, where: str) -> bytes:
    """The bytes of a ``data:[<media type>][;base64],<data>`` URI, whatever its media type."""
    header, comma, payload = uri.partition(",")
    if not comma:
        raise FileFormatError(f"{where}: a data URI with no ',' before its data")
    if header.endswith(";base64"):
        try:
            return base64.b64decode(payload, validate=False)
        except (ValueError, TypeError) as error:
            raise FileFormatError(f"{where}: its base64 data URI does not decode ({error})") from None
    return urllib.parse.unquote_to_bytes(payload)


def _extension(owner, name: str):
    extensions = getattr(owner, "extensions", None)
    value = extensions.get(name) if isinstance(extensions, dict) else None
    return value if isinstance(value, dict) else None


class GltfData:
    """Decodes accessors of one glTF document: buffers, buffer views (meshopt) and Draco primitives.

    ``accessor(index)`` is shape [count, width] (or [count] for SCALAR), normalized integers decoded to
    [0, 1] / [-1, 1]; an accessor a Draco primitive replaced gives its decoded values.
    """

    def __init__(self, gltf, path: Path, glb: bool):
        self.gltf, self.path, self.glb = gltf, path, glb
        self._buffers: dict[int, bytes] = {}
        self._views: dict[int, bytes] = {}
        self._decoded: dict[int, np.ndarray] = {}

    # --- buffers and views ---
    def buffer(self, index: int) -> bytes:
        if index not in self._buffers:
            buffers = self.gltf.buffers or []
            if not isinstance(index, int) or not 0 <= index < len(buffers):
                raise FileFormatError(f"{self.path}: buffer {index!r} does not exist")
            buffer = buffers[index]
            where = f"{self.path}: buffer {index}"
            if buffer.uri is None:
                data = self.gltf.binary_blob() if self.glb and index == 0 else None
                if data is None:
                    fallback = (_extension(buffer, MESHOPT) or {}).get("fallback")
                    raise FileFormatError(
                        f"{where} has no data"
                        + (f" (a {MESHOPT} fallback: its views are compressed elsewhere)" if fallback else "")
                    )
            elif buffer.uri.startswith("data:"):
                data = decode_data_uri(buffer.uri, where)
            else:
                file = self.path.parent / urllib.parse.unquote(buffer.uri)
                if not file.is_file():
                    raise FileFormatError(f"{self.path}: buffer file {buffer.uri!r} is missing")
                data = file.read_bytes()
            length = buffer.byteLength
            if isinstance(length, int) and len(data) < length:
                raise FileFormatError(f"{where} holds {len(data)} bytes, fewer than its byteLength {length}")
            self._buffers[index] = bytes(data)
        return self._buffers[index]

    def view(self, index: int) -> tuple[bytes, int]:
        """A buffer view's bytes and their start in them (0 for a decoded meshopt view)."""
        views = self.gltf.bufferViews or []
        if not isinstance(index, int) or not 0 <= index < len(views):
            raise FileFormatError(f"{self.path}: bufferView {index!r} does not exist")
        view = views[index]
        compressed = _extension(view, MESHOPT)
        if compressed is not None and (index in self._views or not self._has_fallback(view)):
            if index not in self._views:
                self._views[index] = self._meshopt_view(index, compressed)
            return self._views[index], 0
        return self.buffer(view.buffer), view.byteOffset or 0

    def _has_fallback(self, view) -> bool:
        """Whether a meshopt view's own buffer holds real bytes and the decoder is absent (read those)."""
        try:
            require("meshopt", "gltf", f"{MESHOPT} glTF files")
        except MissingPackageError:
            buffer = (self.gltf.buffers or [None])[view.buffer] if isinstance(view.buffer, int) else None
            return buffer is not None and _extension(buffer, MESHOPT) is None and (buffer.uri or view.buffer == 0)
        return False

    def _meshopt_view(self, index: int, spec: dict) -> bytes:
        meshopt = require("meshopt", "gltf", f"{MESHOPT} glTF files")
        where = f"{self.path}: bufferView {index} ({MESHOPT})"
        try:
            count, stride, mode = int(spec["count"]), int(spec["byteStride"]), str(spec["mode"])
            source = self.buffer(int(spec["buffer"]))
            start, length = int(spec.get("byteOffset", 0)), int(spec["byteLength"])
        except (KeyError, TypeError, ValueError) as error:
            raise FileFormatError(f"{where}: incomplete extension object ({error})") from None
        if start < 0 or start + length > len(source):
            raise FileFormatError(f"{where}: its compressed bytes run past buffer {spec['buffer']}")
        try:
            rows = meshopt.decode_gltf_buffer(
                source[start : start + length], count, stride, mode, spec.get("filter", "NONE")
            )
        except Exception as error:  # the codec raises on corrupt data; named here with the view
            raise FileFormatError(f"{where}: does not decode ({error})") from None
        data = np.ascontiguousarray(rows)
        if mode in ("TRIANGLES", "INDICES"):
            data = data.astype({2: np.uint16, 4: np.uint32}.get(stride, np.uint32), copy=False)
        return data.tobytes()

    # --- accessors ---
    def accessor(self, index: int, expect: tuple[str, ...] | None = None, what: str = "accessor") -> np.ndarray:
        """shape [count, width] (or [count] for SCALAR); normalized integers decoded to [0, 1] / [-1, 1]."""
        try:
            return self._accessor(index, expect, what)
        except (FileFormatError, MissingPackageError):
            raise
        except (TypeError, ValueError, IndexError, KeyError, AttributeError, OverflowError) as error:
            # A damaged JSON chunk can leave any field missing or of another type (a null count, a
            # bufferView past the list): named here, with the accessor.
            raise FileFormatError(
                f"{self.path}: {what}: accessor {index} is damaged ({type(error).__name__}: {error})"
            ) from None

    def _accessor(self, index, expect, what) -> np.ndarray:
        try:
            accessor = self.gltf.accessors[index]
        except (IndexError, TypeError):
            raise FileFormatError(f"{self.path}: {what}: accessor {index} does not exist") from None
        if expect is not None and accessor.type not in expect:
            raise FileFormatError(
                f"{self.path}: {what}: accessor {index} is {accessor.type}, expected {'/'.join(expect)}"
            )
        if accessor.componentType not in COMPONENTS or accessor.type not in WIDTHS:
            raise FileFormatError(f"{self.path}: {what}: unsupported accessor {accessor.type}/{accessor.componentType}")
        dtype = np.dtype(COMPONENTS[accessor.componentType]).newbyteorder("<")
        width, count = WIDTHS[accessor.type], accessor.count
        if index in self._decoded:
            values = self._decoded[index]
        elif accessor.bufferView is None:
            values = np.zeros((count, width), dtype=dtype)
        else:
            data, base = self.view(accessor.bufferView)
            view = self.gltf.bufferViews[accessor.bufferView]
            start = base + (accessor.byteOffset or 0)
            element = dtype.itemsize * width
            stride = view.byteStride or element
            end = start + stride * (count - 1) + element if count else start
            if end > len(data) or start < 0:
                raise FileFormatError(f"{self.path}: {what}: accessor {index} runs past its buffer (truncated file?)")
            values = np.ndarray(
                (count, width), dtype=dtype, buffer=data, offset=start, strides=(stride, dtype.itemsize)
            )
            values = values.copy()
        if accessor.sparse is not None and accessor.sparse.count:
            values = self._apply_sparse(accessor, values, dtype, width)
        if accessor.normalized and values.dtype.type in _NORMALIZED_SCALE:
            values = np.maximum(values.astype(np.float64) / _NORMALIZED_SCALE[values.dtype.type], -1.0)
        return values[:, 0] if width == 1 else values

    def _apply_sparse(self, accessor, values, dtype, width):
        sparse = accessor.sparse
        indices_dtype = np.dtype(COMPONENTS[sparse.indices.componentType]).newbyteorder("<")
        data, base = self.view(sparse.indices.bufferView)
        indices = np.frombuffer(
            data, dtype=indices_dtype, count=sparse.count, offset=base + (sparse.indices.byteOffset or 0)
        )
        data, base = self.view(sparse.values.bufferView)
        replaced = np.frombuffer(
            data, dtype=dtype, count=sparse.count * width, offset=base + (sparse.values.byteOffset or 0)
        )
        if indices.size and (int(indices.max()) >= len(values)):
            raise FileFormatError(f"{self.path}: a sparse accessor's index {int(indices.max())} is past {len(values)}")
        values = values.astype(dtype, copy=True)
        values[indices.astype(np.int64)] = replaced.reshape(-1, width)
        return values

    # --- Draco primitives ---
    def decode_primitive(self, primitive, name: str) -> None:
        """Decode a ``KHR_draco_mesh_compression`` primitive once: its accessors then read the decoded data.

        A primitive without the extension, or one whose accessors carry an uncompressed fallback while
        DracoPy is absent, is left to its accessors.
        """
        spec = _extension(primitive, DRACO)
        if spec is None:
            return
        attributes = {key: value for key, value in vars(primitive.attributes).items() if value is not None}
        targets = dict(spec.get("attributes") or {})
        accessors = [attributes.get(key) for key in targets] + [primitive.indices]
        if all(i in self._decoded for i in accessors if i is not None):
            return
        try:
            draco = require("DracoPy", "draco", f"{DRACO} glTF files")
        except MissingPackageError:
            if all(self.gltf.accessors[i].bufferView is not None for i in accessors if i is not None):
                return  # the uncompressed fallback the file carries
            raise
        where = f"{self.path}: mesh {name!r} ({DRACO})"
        try:
            data, base = self.view(spec["bufferView"])
            length = int(self.gltf.bufferViews[spec["bufferView"]].byteLength)
        except (KeyError, TypeError, ValueError) as error:
            raise FileFormatError(f"{where}: incomplete extension object ({error})") from None
        try:
            mesh = draco.decode(data[base : base + length])
            points = None if mesh is None else mesh.points
        except Exception as error:  # DracoPy raises its own kinds on corrupt data
            raise FileFormatError(f"{where}: does not decode ({error})") from None
        if points is None:
            raise FileFormatError(f"{where}: does not decode (no geometry in its {length} bytes)")
        count = len(points)
        for key, unique_id in targets.items():
            if key not in attributes:
                raise FileFormatError(f"{where}: the extension names {key}, which the primitive does not have")
            decoded = mesh.get_attribute_by_unique_id(unique_id)
            accessor = self.gltf.accessors[attributes[key]]
            if decoded is None:
                raise FileFormatError(f"{where}: {key}'s Draco attribute {unique_id} is not in the compressed data")
            values = np.asarray(decoded["data"]).reshape(count, -1)
            if values.shape != (accessor.count, WIDTHS.get(accessor.type, -1)):
                raise FileFormatError(
                    f"{where}: {key} decodes to {values.shape[0]} x {values.shape[1]} values, its accessor says "
                    f"{accessor.count} x {accessor.type}"
                )
            if accessor.normalized and np.issubdtype(values.dtype, np.integer):
                values = values.astype(COMPONENTS.get(accessor.componentType, values.dtype), copy=False)
            self._decoded[attributes[key]] = values
        if primitive.indices is not None:
            faces = np.asarray(mesh.faces, dtype=np.int64).reshape(-1, 1)
            if len(faces) != self.gltf.accessors[primitive.indices].count:
                raise FileFormatError(
                    f"{where}: {len(faces)} indices decoded, its accessor says "
                    f"{self.gltf.accessors[primitive.indices].count}"
                )
            self._decoded[primitive.indices] = faces
