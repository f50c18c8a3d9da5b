// Reads a VRM as a browser app does — three.js's GLTFLoader with three-vrm's VRMLoaderPlugin
// (npm) — sets the expression weights given (JSON), lets three-vrm's expression manager apply
// them, and prints one JSON line: the expressions it found and each mesh's morph target
// influences. Run from a folder whose node_modules holds three and @pixiv/three-vrm.
import { readFileSync } from 'node:fs';
import { GLTFLoader } from 'three/examples/jsm/loaders/GLTFLoader.js';
import { VRMLoaderPlugin } from '@pixiv/three-vrm';

const [file, weights] = process.argv.slice(2);
const bytes = readFileSync(file);
const loader = new GLTFLoader();
loader.register((parser) => new VRMLoaderPlugin(parser));
loader.parse(
  bytes.buffer.slice(bytes.byteOffset, bytes.byteOffset + bytes.byteLength),
  '',
  (gltf) => {
    const vrm = gltf.userData.vrm;
    if (!vrm) {
      console.error('three-vrm found no VRM in', file);
      process.exit(1);
    }
    for (const [name, value] of Object.entries(JSON.parse(weights))) {
      vrm.expressionManager.setValue(name, value);
    }
    vrm.expressionManager.update();
    const meshes = {};
    gltf.scene.traverse((object) => {
      if (object.isMesh && object.morphTargetInfluences) {
        meshes[object.name] = Array.from(object.morphTargetInfluences);
      }
    });
    const expressions = vrm.expressionManager.expressions.map((e) => e.expressionName);
    console.log(JSON.stringify({ expressions, meshes }));
  },
  (error) => {
    console.error(error);
    process.exit(1);
  },
);
