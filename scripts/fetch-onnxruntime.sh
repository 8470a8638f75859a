#!/usr/bin/env bash
# Fetch ONNX Runtime's shared library from the PyPI wheel `onnxruntime==$ORT_VERSION`
# and extract ONLY libonnxruntime.so.<ver> into DEST (default: vendor/onnxruntime/lib
# next to this script). Idempotent: does nothing if the library is already there.
# Prints the absolute path of the library on stdout (all other output goes to stderr).
#
# Usage: scripts/fetch-onnxruntime.sh [DEST_DIR]   (default: vendor/onnxruntime/lib at the repository root)
# Needs: pip (any Python 3 version; the wheel is chosen explicitly by platform tag),
#        and either unzip or python3 (zipfile) to extract.
set -euo pipefail

ORT_VERSION="${ORT_VERSION:-1.31.1}"
HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
DEST="${1:-$HERE/../vendor/onnxruntime/lib}"
LIB="libonnxruntime.so.${ORT_VERSION}"

mkdir -p "$DEST"
DEST="$(cd "$DEST" && pwd)"

if [[ -s "$DEST/$LIB" ]]; then
    ln -sfn "$LIB" "$DEST/libonnxruntime.so"
    echo "$DEST/$LIB"
    exit 0
fi

case "$(uname -m)" in
    x86_64)  PLAT=manylinux_2_28_x86_64 ;;
    aarch64) PLAT=manylinux_2_28_aarch64 ;;
    *) echo "fetch-onnxruntime.sh: unsupported arch $(uname -m)" >&2; exit 1 ;;
esac

PIP=(pip)
command -v pip >/dev/null 2>&1 || PIP=(python3 -m pip)

TMP="$(mktemp -d)"
trap 'rm -rf "$TMP"' EXIT

# Pin python version + platform so the choice does not depend on the local Python:
# the native library inside is identical in every CPython wheel of a release.
"${PIP[@]}" download --no-deps --only-binary=:all: \
    --platform "$PLAT" --python-version 3.11 --implementation cp \
    "onnxruntime==${ORT_VERSION}" -d "$TMP" >&2

WHEEL="$(ls "$TMP"/onnxruntime-"${ORT_VERSION}"-*.whl | head -n1)"
MEMBER="onnxruntime/capi/$LIB"

if command -v unzip >/dev/null 2>&1; then
    unzip -o -j -q "$WHEEL" "$MEMBER" -d "$TMP/out"
else
    python3 - "$WHEEL" "$MEMBER" "$TMP/out" <<'EOF'
import sys, zipfile, os, shutil
whl, member, out = sys.argv[1:]
os.makedirs(out, exist_ok=True)
with zipfile.ZipFile(whl) as z, z.open(member) as src, open(os.path.join(out, os.path.basename(member)), "wb") as dst:
    shutil.copyfileobj(src, dst)
EOF
fi

# atomic-ish install: copy to a temp name in DEST, then rename
cp "$TMP/out/$LIB" "$DEST/.$LIB.partial"
chmod 0755 "$DEST/.$LIB.partial"
mv -f "$DEST/.$LIB.partial" "$DEST/$LIB"
ln -sfn "$LIB" "$DEST/libonnxruntime.so"
echo "fetch-onnxruntime.sh: installed $(du -h "$DEST/$LIB" | cut -f1) $DEST/$LIB" >&2
echo "$DEST/$LIB"
