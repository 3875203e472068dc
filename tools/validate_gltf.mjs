// Validate glTF/GLB files with the Khronos glTF validator; print one JSON report per file (an array).
// usage: node tools/validate_gltf.mjs FILE [FILE...]
import { readFile } from "node:fs/promises";
import { createRequire } from "node:module";

const require = createRequire(import.meta.url);
const validator = require("gltf-validator");

const reports = [];
for (const path of process.argv.slice(2)) {
  const bytes = new Uint8Array(await readFile(path));
  const report = await validator.validateBytes(bytes, { maxIssues: 200, format: path.endsWith(".gltf") ? "gltf" : "glb" });
  report.uri = path;
  reports.push(report);
}
process.stdout.write(JSON.stringify(reports));
