// Validate glTF/GLB files with the Khronos glTF validator; print one JSON report per file (a JSON array).
// Usage: node validate.mjs FILE...   Exit status: 0 when every file has no errors and no warnings, 1 otherwise.
// External resources are never fetched: the project writes self-contained files (GLB or data URIs).
import { readFile } from "node:fs/promises";
import validator from "gltf-validator";

const reports = [];
let bad = 0;
for (const path of process.argv.slice(2)) {
  const data = new Uint8Array(await readFile(path));
  const report = await validator.validateBytes(data, {
    uri: path,
    maxIssues: 200,
    externalResourceFunction: (uri) => Promise.reject(new Error(`external resource refused: ${uri}`)),
  });
  const issues = report.issues;
  reports.push({
    path,
    errors: issues.numErrors,
    warnings: issues.numWarnings,
    infos: issues.numInfos,
    hints: issues.numHints,
    messages: issues.messages.map((m) => ({ code: m.code, severity: m.severity, message: m.message, pointer: m.pointer })),
  });
  if (issues.numErrors || issues.numWarnings) bad += 1;
}
process.stdout.write(JSON.stringify(reports, null, 1) + "\n");
process.exit(bad ? 1 : 0);
