#!/usr/bin/env bash
# Vendor the Javascript the built book needs to render offline into book/_vendor/
# (gitignored): the ipywidgets HTML manager, require.js and MathJax 3, fetched
# with `npm pack` from the npm registry. Idempotent: a pinned version already
# unpacked is kept, so a second run takes well under a second.
#
# book/_config.yml points at them (paths are relative to html_static_path):
#   html_static_path: [_vendor]
#   nb_ipywidgets_js: {requirejs/require.min.js: {}, html-manager/embed-amd.js: {}}
#   mathjax_path: mathjax/tex-mml-chtml.js
set -euo pipefail

HTML_MANAGER=1.0.15   # ipywidgets 8 (html-manager 1.x speaks widget protocol 2)
REQUIREJS=2.3.8
MATHJAX=3.2.2         # Sphinx's default is MathJax 3, tex-mml-chtml

root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
vendor="$root/book/_vendor"
mkdir -p "$vendor"

# fetch NAME VERSION DEST: unpack the npm tarball of NAME@VERSION into $tmp/DEST
fetch() {
  local name="$1" version="$2" dest="$3"
  local stamp="$vendor/.$dest.version"
  if [[ -f "$stamp" && "$(cat "$stamp")" == "$version" ]]; then
    return 1
  fi
  echo "vendor_js: fetching $name@$version" >&2
  (cd "$tmp" && npm pack --silent "$name@$version" > "$dest.tgz.name")
  mkdir -p "$tmp/$dest"
  tar -xzf "$tmp/$(cat "$tmp/$dest.tgz.name")" -C "$tmp/$dest"
  return 0
}

tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT

if fetch @jupyter-widgets/html-manager "$HTML_MANAGER" html-manager; then
  rm -rf "$vendor/html-manager"; mkdir -p "$vendor/html-manager"
  cp "$tmp/html-manager/package/dist/embed-amd.js" "$vendor/html-manager/"
  echo "$HTML_MANAGER" > "$vendor/.html-manager.version"
fi

if fetch requirejs "$REQUIREJS" requirejs; then
  rm -rf "$vendor/requirejs"; mkdir -p "$vendor/requirejs"
  cp "$tmp/requirejs/package/require.js" "$vendor/requirejs/require.min.js"
  echo "$REQUIREJS" > "$vendor/.requirejs.version"
fi

if fetch mathjax "$MATHJAX" mathjax; then
  # es5/ is the browser build: the component files and the fonts they load by relative path
  rm -rf "$vendor/mathjax"
  cp -r "$tmp/mathjax/package/es5" "$vendor/mathjax"
  echo "$MATHJAX" > "$vendor/.mathjax.version"
fi

# ipywidgets 8 typesets widget labels with MathJax 2's API (MathJax.Hub.Queue) whenever
# window.MathJax exists; under MathJax 3 that throws and no widget renders. This shim
# gives MathJax 3 a Hub.Queue that typesets through typesetPromise. book/_config.yml
# loads it on every page (html_js_files).
cat > "$vendor/ipywidgets-mathjax3-shim.js.tmp" <<'JS'
(function () {
  function shim() {
    var mj = window.MathJax;
    if (mj === undefined || mj.Hub !== undefined) return;
    mj.Hub = {
      Queue: function (job) {  // job: ["Typeset", MathJax.Hub, element]
        var el = job && job[2];
        if (window.MathJax && window.MathJax.typesetPromise) {
          window.MathJax.typesetPromise(el ? [el] : undefined).catch(function () {});
        }
      }
    };
  }
  shim();  // MathJax 3 replaces a configuration object with its own when it loads: shim again after
  document.addEventListener("DOMContentLoaded", shim);
  window.addEventListener("load", shim);
})();
JS
mv "$vendor/ipywidgets-mathjax3-shim.js.tmp" "$vendor/ipywidgets-mathjax3-shim.js"

for f in ipywidgets-mathjax3-shim.js html-manager/embed-amd.js requirejs/require.min.js mathjax/tex-mml-chtml.js; do
  [[ -s "$vendor/$f" ]] || { echo "vendor_js: $vendor/$f is missing" >&2; exit 1; }
done
