#!/usr/bin/env bash
# Validate glTF / GLB files with the Khronos glTF-Validator (npm package `gltf-validator`).
#
#   .ci/validate_gltf.sh FILE.glb [FILE.gltf ...]
#
# The validator is installed on first use into a local cache folder (never globally):
# $GLTF_VALIDATOR_DIR, default .ci/node beside this script. Prints the validator's summary and
# every message; exits 0 when no file has an error (warnings, infos and hints are printed but
# allowed), 1 when some file has errors, 2 on usage or installation problems.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
cache="${GLTF_VALIDATOR_DIR:-$here/node}"
if [ "$#" -lt 1 ]; then
    echo "usage: $0 FILE.glb [FILE ...]" >&2
    exit 2
fi
if ! command -v node >/dev/null 2>&1 || ! command -v npm >/dev/null 2>&1; then
    echo "validate_gltf: node and npm are needed" >&2
    exit 2
fi
if [ ! -f "$cache/node_modules/gltf-validator/package.json" ]; then
    mkdir -p "$cache"
    if ! npm install --silent --no-audit --no-fund --prefix "$cache" gltf-validator >&2; then
        echo "validate_gltf: npm install gltf-validator into $cache failed" >&2
        exit 2
    fi
fi
NODE_PATH="$cache/node_modules" node - "$@" <<'JS'
const fs = require("fs");
const path = require("path");
const validator = require("gltf-validator");

async function check(file) {
  const bytes = new Uint8Array(fs.readFileSync(file));
  const dir = path.dirname(file);
  const report = await validator.validateBytes(bytes, {
    uri: path.basename(file),
    maxIssues: 200,
    // external buffers/images of a .gltf resolve next to the file; a GLB needs none
    externalResourceFunction: (uri) =>
      new Promise((resolve, reject) => {
        fs.readFile(path.join(dir, decodeURIComponent(uri)), (err, data) =>
          err ? reject(err.toString()) : resolve(new Uint8Array(data)));
      }),
  });
  const is = report.issues;
  console.log(`${file}: ${is.numErrors} errors, ${is.numWarnings} warnings, ` +
              `${is.numInfos} infos, ${is.numHints} hints (validator ${report.validatorVersion})`);
  const sev = ["error", "warning", "info", "hint"];
  for (const m of is.messages) {
    console.log(`  ${sev[m.severity] || m.severity}: ${m.code} ${m.pointer || ""} ${m.message}`);
  }
  return is.numErrors;
}

(async () => {
  let errors = 0;
  for (const f of process.argv.slice(2)) {
    try {
      errors += await check(f);
    } catch (e) {
      console.log(`${f}: cannot be validated: ${e}`);
      errors += 1;
    }
  }
  process.exit(errors ? 1 : 0);
})();
JS
