// Runs the Khronos glTF-Validator (npm `gltf-validator`) on each GLB given; prints one JSON line
// per file (error and warning counts, the first messages) and exits 1 if any has an error.
const fs = require('fs');
const validator = require('gltf-validator');

(async () => {
  let failed = false;
  for (const file of process.argv.slice(2)) {
    const report = await validator.validateBytes(new Uint8Array(fs.readFileSync(file)), { uri: file, maxIssues: 100 });
    const { numErrors, numWarnings, numInfos, messages } = report.issues;
    console.log(JSON.stringify({ file, numErrors, numWarnings, numInfos, messages: messages.slice(0, 20) }));
    failed = failed || numErrors > 0;
  }
  process.exit(failed ? 1 : 0);
})().catch((e) => {
  console.error(e);
  process.exit(2);
});
