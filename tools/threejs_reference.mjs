// three.js's positions of every mesh of a glTF scene at a few clip times: the outside reference
// tests/test_gltf.py compares warp_skin's whole-scene deformation with (tests/data/robot_*threejs.json).
//
//   cd tools && npm install --no-save three@0.170.0 draco3d@1.5.7 && node threejs_reference.mjs ../../shared/assets/RobotExpressive.glb \
//       ../tests/data/robot_threejs.json Wave:0.77 Walking:0.4
//
// Compressed files are decoded as three.js decodes them: KHR_draco_mesh_compression by DRACOLoader's own
// worker code, run in this process (Node has no Web Worker) over Google's Draco decoder for Node (draco3d,
// the same decoder as the browser build three loads), and EXT_meshopt_compression by three's MeshoptDecoder.
//
// For each mesh three.js builds (a Mesh or SkinnedMesh a primitive), every 7th vertex: its rest POSITION
// (to match it to warp_skin's primitive) and its world position at each clip time (morph targets and
// skinning applied by three.js's getVertexPosition, then the mesh's world matrix).
import { readFileSync, writeFileSync } from "node:fs";
import { resolveObjectURL } from "node:buffer";
import { dirname } from "node:path";
import * as THREE from "three";
import { GLTFLoader } from "three/examples/jsm/loaders/GLTFLoader.js";
import { DRACOLoader } from "three/examples/jsm/loaders/DRACOLoader.js";
import draco3d from "draco3d";
import { MeshoptDecoder } from "three/examples/jsm/libs/meshopt_decoder.module.js";


// A Web Worker stand-in: runs the worker source DRACOLoader builds (its DRACOWorker and the decoder) here.
globalThis.Worker = class {
  constructor(url) {
    this.ready = resolveObjectURL(url).text().then((body) => {
      const self = Object.assign(Object.create(globalThis), {
        postMessage: (data) => setTimeout(() => this.onmessage({ data })),
        draco3d: draco3d,
      });
      return new Function("self", `let onmessage;\n${body}\nreturn onmessage;`)(self);
    });
  }
  postMessage(data) { this.ready.then((handler) => handler({ data })); }
  terminate() {}
};

// DRACOLoader's worker code with Google's decoder for Node (draco3d) in place of the browser build it loads.
class LocalDRACOLoader extends DRACOLoader {
  _loadLibrary(url, responseType) {
    if (responseType === "arraybuffer") return Promise.resolve(new ArrayBuffer(0));
    return Promise.resolve(
      "var DracoDecoderModule = (config) => { self.draco3d.createDecoderModule({ onModuleLoaded: config.onModuleLoaded }); };",
    );
  }
}

const [input, output, ...poses] = process.argv.slice(2);
const data = readFileSync(input);
const buffer = data.buffer.slice(data.byteOffset, data.byteOffset + data.byteLength);
const STEP = 7;
const r = (x) => Math.round(x * 1e6) / 1e6; // micrometre steps: far below the test's tolerance

await MeshoptDecoder.ready;
const loader = new GLTFLoader();
loader.setDRACOLoader(new LocalDRACOLoader());
loader.setMeshoptDecoder(MeshoptDecoder);
loader.parse(buffer, dirname(input) + "/", (gltf) => {
  const scene = gltf.scene;
  const meshes = [];
  scene.traverse((object) => { if (object.isMesh) meshes.push(object); });
  const result = { step: STEP, poses: poses, meshes: [] };
  for (const mesh of meshes) {
    const position = mesh.geometry.attributes.position;
    const rest = [];
    for (let i = 0; i < position.count; i += STEP) rest.push([r(position.getX(i)), r(position.getY(i)), r(position.getZ(i))]);
    result.meshes.push({ name: mesh.name, count: position.count, skinned: !!mesh.isSkinnedMesh, rest, posed: [] });
  }
  for (const pose of poses) {
    const [clipName, time] = pose.split(":");
    const clip = gltf.animations.find((c) => c.name === clipName);
    const mixer = new THREE.AnimationMixer(scene);
    mixer.clipAction(clip).play();
    mixer.setTime(Number(time));
    scene.updateMatrixWorld(true);
    meshes.forEach((mesh, m) => {
      if (mesh.isSkinnedMesh) mesh.skeleton.update();
      const target = new THREE.Vector3();
      const posed = [];
      for (let i = 0; i < mesh.geometry.attributes.position.count; i += STEP) {
        mesh.getVertexPosition(i, target);
        target.applyMatrix4(mesh.matrixWorld);
        posed.push([r(target.x), r(target.y), r(target.z)]);
      }
      result.meshes[m].posed.push(posed);
    });
    mixer.stopAllAction();
    mixer.uncacheRoot(scene);
  }
  writeFileSync(output, JSON.stringify(result));
  console.log(`wrote ${output}: ${meshes.length} meshes, ${poses.length} poses`);
  process.exit(0);
}, (error) => { console.error(error); process.exit(1); });
