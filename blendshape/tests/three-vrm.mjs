// Reads a VRM as a browser app does — three.js's GLTFLoader with three-vrm's VRMLoaderPlugin
// (npm) — and prints one JSON line.
//
//   three-vrm.mjs AVATAR WEIGHTS        sets the expression weights given (a JSON object), lets
//                                       three-vrm's expression manager apply them, and prints the
//                                       expressions it found and each mesh's morph influences;
//   three-vrm.mjs AVATAR --vrma FILE T… plays the VRM Animation FILE on the avatar
//                                       (VRMAnimationLoaderPlugin, createVRMAnimationClip, an
//                                       AnimationMixer) and prints every expression's weight at
//                                       each time T (seconds).
//
// Run from a folder whose node_modules holds three, @pixiv/three-vrm and
// @pixiv/three-vrm-animation.
import { readFileSync } from 'node:fs';
import { AnimationMixer, LoopOnce } from 'three';
import { GLTFLoader } from 'three/examples/jsm/loaders/GLTFLoader.js';
import { VRMLoaderPlugin } from '@pixiv/three-vrm';
import { VRMAnimationLoaderPlugin, createVRMAnimationClip } from '@pixiv/three-vrm-animation';

const load = (file) =>
  new Promise((resolve, reject) => {
    const bytes = readFileSync(file);
    const loader = new GLTFLoader();
    loader.register((parser) => new VRMLoaderPlugin(parser));
    loader.register((parser) => new VRMAnimationLoaderPlugin(parser));
    loader.parse(bytes.buffer.slice(bytes.byteOffset, bytes.byteOffset + bytes.byteLength), '', resolve, reject);
  });

const [file, ...rest] = process.argv.slice(2);
const gltf = await load(file);
const vrm = gltf.userData.vrm;
if (!vrm) {
  console.error('three-vrm found no VRM in', file);
  process.exit(1);
}
const expressions = vrm.expressionManager.expressions.map((e) => e.expressionName);
if (rest[0] === '--vrma') {
  const animation = (await load(rest[1])).userData.vrmAnimations?.[0];
  if (!animation) {
    console.error('three-vrm found no VRM Animation in', rest[1]);
    process.exit(1);
  }
  const mixer = new AnimationMixer(vrm.scene);
  // Played once and held at its end, so a time at the last key reads the last frame (a looping
  // action wraps it to the first).
  const action = mixer.clipAction(createVRMAnimationClip(animation, vrm));
  action.setLoop(LoopOnce, 1);
  action.clampWhenFinished = true;
  action.play();
  const frames = rest.slice(2).map((t) => {
    mixer.setTime(Number(t));
    return Object.fromEntries(expressions.map((name) => [name, vrm.expressionManager.getValue(name)]));
  });
  console.log(JSON.stringify({ expressions, frames }));
} else {
  for (const [name, value] of Object.entries(JSON.parse(rest[0]))) {
    vrm.expressionManager.setValue(name, value);
  }
  vrm.expressionManager.update();
  const meshes = {};
  gltf.scene.traverse((object) => {
    if (object.isMesh && object.morphTargetInfluences) {
      meshes[object.name] = Array.from(object.morphTargetInfluences);
    }
  });
  console.log(JSON.stringify({ expressions, meshes }));
}
