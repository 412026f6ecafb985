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

# Two shims that let ipywidgets 8's static widgets work inside the book's theme;
# book/_config.yml loads this file on every page (html_js_files), before the
# theme's deferred scripts run.
# 1. ipywidgets typesets widget labels with MathJax 2's API (MathJax.Hub.Queue) whenever
#    window.MathJax exists; under MathJax 3 that throws and no widget renders. Give
#    MathJax 3 a Hub.Queue that typesets through typesetPromise.
# 2. The theme's Font Awesome (SVG + JS) replaces every <i class="fa ..."> with an <svg>;
#    the Play widget then finds no <i> to switch between play and pause and throws, so
#    it never plays. "nest" puts the <svg> inside the <i> instead.
cat > "$vendor/ipywidgets-shims.js.tmp" <<'JS'
window.FontAwesomeConfig = Object.assign(window.FontAwesomeConfig || {}, {autoReplaceSvg: "nest"});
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
mv "$vendor/ipywidgets-shims.js.tmp" "$vendor/ipywidgets-shims.js"
rm -f "$vendor/ipywidgets-mathjax3-shim.js"

for f in ipywidgets-shims.js html-manager/embed-amd.js requirejs/require.min.js mathjax/tex-mml-chtml.js; do
  [[ -s "$vendor/$f" ]] || { echo "vendor_js: $vendor/$f is missing" >&2; exit 1; }
done
