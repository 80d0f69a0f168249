// Validate GLB files with the Khronos glTF-Validator (npm package gltf-validator).
//
// Usage: node tests/js/validate_glb.mjs FILE.glb [FILE.glb ...]
// Prints one JSON object per run on stdout:
//   {"results": [{"file", "errors", "warnings", "infos", "hints", "messages": [{code, severity, message, pointer}]}]}
// severity: 0 error, 1 warning, 2 info, 3 hint. Exit status 0 when every file has 0 errors and
// 0 warnings, 1 otherwise, 2 for a usage or I/O problem.
import { readFile } from 'node:fs/promises';
import validator from 'gltf-validator';

const files = process.argv.slice(2);
if (files.length === 0) {
  console.error('usage: node tests/js/validate_glb.mjs FILE.glb [...]');
  process.exit(2);
}

const results = [];
let ok = true;
for (const file of files) {
  let bytes;
  try {
    bytes = new Uint8Array(await readFile(file));
  } catch (err) {
    console.error(`${file}: cannot read: ${err.message}`);
    process.exit(2);
  }
  // externalResourceFunction: a GLB from signscale embeds everything; any external URI is an error.
  const report = await validator.validateBytes(bytes, {
    uri: file,
    maxIssues: 200,
    externalResourceFunction: (uri) => Promise.reject(new Error(`external resource not allowed: ${uri}`)),
  });
  const issues = report.issues;
  results.push({
    file,
    errors: issues.numErrors,
    warnings: issues.numWarnings,
    infos: issues.numInfos,
    hints: issues.numHints,
    messages: issues.messages.map((m) => ({ code: m.code, severity: m.severity, message: m.message, pointer: m.pointer })),
  });
  if (issues.numErrors > 0 || issues.numWarnings > 0) ok = false;
}
// exitCode (not process.exit) so that a large report on a pipe is flushed completely
process.exitCode = ok ? 0 : 1;
process.stdout.write(JSON.stringify({ results }) + '\n');
