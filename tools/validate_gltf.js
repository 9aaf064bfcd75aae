// Validate glTF/GLB files with the Khronos glTF-Validator and print its JSON report(s).
//
//   node tools/validate_gltf.js FILE...
//
// The validator is the npm package tools/test.sh installs into .ci/node (git-ignored); a
// GLTF_VALIDATOR_PATH environment variable names another node_modules folder holding it.
// Prints one report per file (a JSON array when given several) and exits 0 when every file has
// no errors, 1 when one has, 2 when the validator or a file cannot be read.
"use strict";
const fs = require("fs");
const path = require("path");

const folders = [process.env.GLTF_VALIDATOR_PATH, path.join(__dirname, "..", ".ci", "node", "node_modules")];
let validator;
try {
  validator = require(require.resolve("gltf-validator", { paths: folders.filter(Boolean) }));
} catch (error) {
  console.error(`gltf-validator is not installed (looked in ${folders.filter(Boolean).join(", ")}): ` +
                "run bash tools/test.sh, or npm install --prefix .ci/node --no-save gltf-validator");
  process.exit(2);
}

async function main(files) {
  if (files.length === 0) {
    console.error("usage: node tools/validate_gltf.js FILE...");
    return 2;
  }
  const reports = [];
  for (const file of files) {
    let data;
    try {
      data = fs.readFileSync(file);
    } catch (error) {
      console.error(`${file}: ${error.message}`);
      return 2;
    }
    // maxIssues 0: every issue, not the first hundred.
    reports.push(await validator.validateBytes(new Uint8Array(data), { uri: path.basename(file), maxIssues: 0 }));
  }
  console.log(JSON.stringify(reports.length === 1 ? reports[0] : reports, null, 2));
  return reports.some((report) => report.issues.numErrors > 0) ? 1 : 0;
}

main(process.argv.slice(2)).then((code) => process.exit(code), (error) => {
  console.error(String(error && error.stack || error));
  process.exit(2);
});
