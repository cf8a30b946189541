#!/usr/bin/env bash
# Install the UI's third-party browser files (three.js, Swagger UI) from the npm registry and copy the few
# the server serves into server/static/vendor/ (gitignored). Nothing is fetched from a CDN at run time.
# Idempotent: a second run with the same package-lock.json and this script does nothing.
set -euo pipefail
script=$(realpath "$0")
cd "$(dirname "$script")/../server/static"
stamp=vendor/.installed
if [[ -f $stamp && $stamp -nt package-lock.json && $stamp -nt $script ]]; then exit 0; fi
command -v npm >/dev/null || { apt-get update -q && apt-get install -y -q nodejs npm; }
# --ignore-scripts: swagger-ui-dist depends on a telemetry postinstall (@scarf/scarf) that must not run.
npm ci --ignore-scripts --no-audit --no-fund --loglevel=error
rm -rf vendor.tmp && mkdir -p vendor.tmp/three/addons/{loaders,controls,utils,exporters} vendor.tmp/swagger-ui
t=node_modules/three
cp $t/build/three.module.js $t/build/three.core.js $t/LICENSE vendor.tmp/three/
cp $t/examples/jsm/loaders/GLTFLoader.js vendor.tmp/three/addons/loaders/
cp $t/examples/jsm/controls/OrbitControls.js vendor.tmp/three/addons/controls/
# the UI's OBJ, PLY and STL downloads, converted in the browser from the stored GLB (static/app/convert.js)
cp $t/examples/jsm/exporters/{OBJ,PLY,STL}Exporter.js vendor.tmp/three/addons/exporters/
cp $t/examples/jsm/utils/BufferGeometryUtils.js $t/examples/jsm/utils/SkeletonUtils.js vendor.tmp/three/addons/utils/
s=node_modules/swagger-ui-dist
cp $s/swagger-ui-bundle.js $s/swagger-ui.css $s/favicon-32x32.png $s/LICENSE $s/NOTICE vendor.tmp/swagger-ui/
node -e 'const l=require("./package-lock.json").packages; console.log(JSON.stringify(
  {three: l["node_modules/three"].version, "swagger-ui-dist": l["node_modules/swagger-ui-dist"].version}))' \
  > vendor.tmp/versions.json
rm -rf vendor && mv vendor.tmp vendor && touch "$stamp"
echo "UI bundle installed in server/static/vendor ($(cat vendor/versions.json))"
