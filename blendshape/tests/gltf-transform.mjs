// glTF-Transform (npm) reads each file given, as a pipeline tool would, and prints one JSON
// line: per mesh its primitives' vertex and morph target counts, target names and POSITION
// values; per animation its channels' node, path, key count and output values. Meshopt-
// compressed files are decoded by meshoptimizer's own JavaScript decoder.
//   node gltf-transform.mjs FILE…
import { NodeIO } from '@gltf-transform/core';
import { ALL_EXTENSIONS } from '@gltf-transform/extensions';
import { MeshoptDecoder } from 'meshoptimizer';

await MeshoptDecoder.ready;
const io = new NodeIO().registerExtensions(ALL_EXTENSIONS).registerDependencies({ 'meshopt.decoder': MeshoptDecoder });
const files = {};
for (const path of process.argv.slice(2)) {
  const root = (await io.read(path)).getRoot();
  files[path] = {
    meshes: root.listMeshes().map((mesh) => ({
      name: mesh.getName(),
      targetNames: mesh.getExtras().targetNames ?? null,
      primitives: mesh.listPrimitives().map((p) => ({
        vertices: p.getAttribute('POSITION').getCount(),
        targets: p.listTargets().length,
        position: Array.from(p.getAttribute('POSITION').getArray()),
        normalized: p.getAttribute('POSITION').getNormalized(),
      })),
    })),
    animations: root.listAnimations().map((a) => ({
      name: a.getName(),
      channels: a.listChannels().map((c) => ({
        node: c.getTargetNode()?.getName() ?? null,
        path: c.getTargetPath(),
        keys: c.getSampler().getInput().getCount(),
        output: Array.from(c.getSampler().getOutput().getArray()),
      })),
    })),
  };
}
console.log(JSON.stringify(files));
