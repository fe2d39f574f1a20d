// three.js's positions of every mesh of a glTF scene at a few clip times: the outside reference
// tests/test_gltf.py compares warp_skin's whole-scene deformation with (tests/data/robot_threejs.json).
//
//   cd tools && npm install three@0.170.0 && node threejs_reference.mjs ../../shared/assets/RobotExpressive.glb \
//       ../tests/data/robot_threejs.json Wave:0.77 Walking:0.4
//
// For each mesh three.js builds (a Mesh or SkinnedMesh a primitive), every 7th vertex: its rest POSITION
// (to match it to warp_skin's primitive) and its world position at each clip time (morph targets and
// skinning applied by three.js's getVertexPosition, then the mesh's world matrix).
import { readFileSync, writeFileSync } from "node:fs";
import * as THREE from "three";
import { GLTFLoader } from "three/examples/jsm/loaders/GLTFLoader.js";

const [input, output, ...poses] = process.argv.slice(2);
const data = readFileSync(input);
const buffer = data.buffer.slice(data.byteOffset, data.byteOffset + data.byteLength);
const STEP = 7;
const r = (x) => Math.round(x * 1e6) / 1e6; // micrometre steps: far below the test's tolerance

new GLTFLoader().parse(buffer, "", (gltf) => {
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
}, (error) => { console.error(error); process.exit(1); });
