"""Interactive 3D viewer: one self-contained HTML page (three.js inlined, no network).

The page holds the meshes (simplified to at most ``max_faces`` triangles each for the
browser) as base64 Float32/Uint32 arrays, the control points, and three.js r187 with
its OrbitControls, bundled from the npm package by ``tools/viewer_bundle/build.sh``
and committed in ``viewer_assets/`` (MIT licence beside it): a page opens offline,
from a file or from the Snakemake report, in any WebGL browser. Drag rotates, the
wheel zooms, right-drag pans; a checkbox per mesh and per group of points toggles
them; buttons give an oblique, the anterior, left lateral, superior and posterior views
(LPS, superior up).

The page prints ``VIEWER_READY`` on the console after its first frame and
``VIEWER_ERROR`` with the message on any script error (the browser test reads both).
"""
from __future__ import annotations

import base64
import json
import re
from pathlib import Path

import fast_simplification
import numpy as np

from vertebraflow.io import atomic_output

ASSETS = Path(__file__).with_name("viewer_assets")
BUNDLE = ASSETS / "three.bundle.min.js"
COLOURS = ["#f1d691", "#90c694", "#e89c8b", "#8fb3db", "#d9a8d6", "#99d1d1", "#edbc73", "#c1c199"]


def simplify(vertices, faces, max_faces):
    """At most ``max_faces`` triangles for display (fast-simplification's quadric
    decimation; topology is not kept, which a picture does not need)."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    if max_faces is None or len(f) <= max_faces:
        return v, f
    dv, df = fast_simplification.simplify(v.astype(np.float32), f.astype(np.int32),
                                          target_reduction=1.0 - float(max_faces) / len(f))
    return np.asarray(dv, dtype=np.float64), np.asarray(df, dtype=np.int64)


def _b64(array, dtype):
    return base64.b64encode(np.ascontiguousarray(array, dtype=dtype).tobytes()).decode("ascii")


def page(title, meshes, points=(), subtitle="", max_faces=30000):
    """The HTML text.

    ``meshes``: dicts ``{name, vertices, faces, colour?, visible?, edges?}``; ``points``:
    dicts ``{group, name, position}`` (patient mm). Colours default to one per mesh.
    """
    items = []
    for i, m in enumerate(meshes):
        v, f = simplify(m["vertices"], m["faces"], max_faces)
        items.append({"name": str(m["name"]), "colour": m.get("colour") or COLOURS[i % len(COLOURS)],
                      "visible": bool(m.get("visible", True)), "edges": bool(m.get("edges", False)),
                      "positions": _b64(v, "<f4"), "indices": _b64(f, "<u4"),
                      "faces": int(len(f))})
    pts = [{"group": str(p["group"]), "name": str(p["name"]),
            "position": [round(float(c), 4) for c in p["position"]]} for p in points]
    data = json.dumps({"title": title, "subtitle": subtitle, "meshes": items, "points": pts},
                      separators=(",", ":"))
    values = {"TITLE": _escape(title), "SUBTITLE": _escape(subtitle),
              "THREE": BUNDLE.read_text(encoding="utf-8").replace("</script", "<\\/script"),
              "DATA": data.replace("</", "<\\/")}
    # one pass over the template: the inserted texts are not scanned for markers again
    return re.sub(r"__(TITLE|SUBTITLE|THREE|DATA)__", lambda m: values[m.group(1)], _TEMPLATE)


def write_viewer(path, title, meshes, points=(), subtitle="", max_faces=30000):
    """Write :func:`page` atomically; returns the path."""
    text = page(title, meshes, points, subtitle=subtitle, max_faces=max_faces)
    with atomic_output(path) as tmp:
        Path(tmp).write_text(text, encoding="utf-8")
    return Path(path)


def _escape(text):
    return (str(text).replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;"))


_TEMPLATE = r"""<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>__TITLE__</title>
<style>
  html, body { margin: 0; height: 100%; overflow: hidden; font: 14px/1.35 Arial, Helvetica, sans-serif; }
  #view { position: absolute; inset: 0; width: 100%; height: 100%; display: block;
          background: linear-gradient(#c1c3e8, #7478be); }
  #panel { position: absolute; top: 10px; left: 10px; max-width: 300px; max-height: calc(100% - 40px);
           overflow: auto; background: rgba(250, 250, 252, 0.9); border-radius: 6px; padding: 10px 12px;
           box-shadow: 0 1px 4px rgba(0, 0, 0, 0.3); }
  #panel h1 { font-size: 15px; margin: 0 0 2px; }
  #panel .sub { color: #445; font-size: 12px; margin-bottom: 8px; }
  #panel h2 { font-size: 13px; margin: 10px 0 4px; }
  #panel label { display: block; cursor: pointer; white-space: nowrap; }
  .swatch { display: inline-block; width: 11px; height: 11px; border-radius: 2px; margin: 0 4px 0 2px;
            border: 1px solid #666; vertical-align: -1px; }
  #panel button { margin: 2px 2px 0 0; padding: 2px 7px; font-size: 12px; }
  #help { color: #556; font-size: 11px; margin-top: 8px; }
  #error { position: absolute; bottom: 10px; left: 10px; color: #900; background: #fff; padding: 4px 8px;
           display: none; }
</style>
</head>
<body>
<canvas id="view"></canvas>
<div id="panel">
  <h1>__TITLE__</h1>
  <div class="sub">__SUBTITLE__</div>
  <h2>Models</h2><div id="meshes"></div>
  <div id="pointsbox"><h2>Control points</h2><div id="points"></div></div>
  <h2>View</h2>
  <button data-view="oblique">Oblique</button><button data-view="anterior">Anterior</button><button data-view="left">Left</button><button
   data-view="superior">Superior</button><button data-view="posterior">Posterior</button>
  <div id="help">Drag: rotate &middot; wheel: zoom &middot; right-drag: pan. LPS patient mm.</div>
</div>
<div id="error"></div>
<script>
window.addEventListener("error", function (e) {
  console.error("VIEWER_ERROR " + (e.message || e));
  var box = document.getElementById("error"); box.style.display = "block"; box.textContent = e.message || String(e);
});
</script>
<script>/* three.js r187, MIT licence (viewer_assets/LICENSE.three.txt) */
__THREE__
</script>
<script>
const DATA = __DATA__;
(function () {
  function decode(b64, Type) {
    const bin = atob(b64), bytes = new Uint8Array(bin.length);
    for (let i = 0; i < bin.length; i++) bytes[i] = bin.charCodeAt(i);
    return new Type(bytes.buffer);
  }
  const canvas = document.getElementById("view");
  const renderer = new THREE.WebGLRenderer({ canvas, antialias: true, alpha: true, preserveDrawingBuffer: true });
  renderer.setPixelRatio(window.devicePixelRatio || 1);
  const scene = new THREE.Scene();
  const camera = new THREE.PerspectiveCamera(30, 1, 1, 10000);
  camera.up.set(0, 0, 1);  // superior up
  // a key light and a weaker fill light that follow the camera, a dim sky/ground fill (Slicer's light kit, roughly)
  scene.add(new THREE.HemisphereLight(0xffffff, 0x404050, 0.55));
  const key = new THREE.DirectionalLight(0xffffff, 1.8), fill = new THREE.DirectionalLight(0xffffff, 0.6);
  camera.add(key); key.position.set(0.5, 0.7, 1);
  camera.add(fill); fill.position.set(-0.7, -0.3, 0.6);
  scene.add(camera);

  const lo = [Infinity, Infinity, Infinity], hi = [-Infinity, -Infinity, -Infinity];
  function grow(p) { for (let k = 0; k < 3; k++) { lo[k] = Math.min(lo[k], p[k]); hi[k] = Math.max(hi[k], p[k]); } }
  const meshBox = document.getElementById("meshes");
  for (const m of DATA.meshes) {
    const pos = decode(m.positions, Float32Array), idx = decode(m.indices, Uint32Array);
    for (let i = 0; i < pos.length; i += 3) grow([pos[i], pos[i + 1], pos[i + 2]]);
    const geo = new THREE.BufferGeometry();
    geo.setAttribute("position", new THREE.BufferAttribute(pos, 3));
    geo.setIndex(new THREE.BufferAttribute(idx, 1));
    geo.computeVertexNormals();
    const group = new THREE.Group();
    group.add(new THREE.Mesh(geo, new THREE.MeshPhongMaterial({
      color: m.colour, specular: 0x222222, shininess: 25, side: THREE.DoubleSide,
      polygonOffset: m.edges, polygonOffsetFactor: 1, polygonOffsetUnits: 1 })));
    if (m.edges) group.add(new THREE.LineSegments(new THREE.WireframeGeometry(geo),
      new THREE.LineBasicMaterial({ color: 0x5a4d33 })));
    group.visible = m.visible;
    scene.add(group);
    const label = document.createElement("label");
    label.innerHTML = '<input type="checkbox"' + (m.visible ? " checked" : "") + '><span class="swatch" style="background:'
      + m.colour + '"></span>' + m.name + ' <small>(' + m.faces.toLocaleString("en") + ' faces)</small>';
    label.firstChild.addEventListener("change", function () { group.visible = this.checked; draw(); });
    meshBox.appendChild(label);
  }
  const extent = Math.max(hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]) || 100;
  const groups = {};
  for (const p of DATA.points) { (groups[p.group] = groups[p.group] || []).push(p); grow(p.position); }
  const pointBox = document.getElementById("points");
  const sphere = new THREE.SphereGeometry(extent * 0.012, 16, 12);
  const red = new THREE.MeshPhongMaterial({ color: 0xd01818, specular: 0x553333, shininess: 40 });
  for (const [name, pts] of Object.entries(groups)) {
    const inst = new THREE.InstancedMesh(sphere, red, pts.length), mat = new THREE.Matrix4();
    pts.forEach(function (p, i) { mat.makeTranslation(p.position[0], p.position[1], p.position[2]); inst.setMatrixAt(i, mat); });
    scene.add(inst);
    const label = document.createElement("label");
    label.innerHTML = '<input type="checkbox" checked>' + name + ' <small>(' + pts.length + ' points)</small>';
    label.title = pts.map(function (p) { return p.name + ": " + p.position.join(", "); }).join("\n");
    label.firstChild.addEventListener("change", function () { inst.visible = this.checked; draw(); });
    pointBox.appendChild(label);
  }
  if (!DATA.points.length) document.getElementById("pointsbox").style.display = "none";

  const centre = new THREE.Vector3((lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, (lo[2] + hi[2]) / 2);
  const radius = 0.5 * Math.hypot(hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]);
  const controls = new THREE.OrbitControls(camera, canvas);
  controls.target.copy(centre);
  controls.enableDamping = false;
  const VIEWS = { oblique: [0.55, -0.75, 0.38, 0, 0, 1], anterior: [0, -1, 0, 0, 0, 1], posterior: [0, 1, 0, 0, 0, 1], left: [1, 0, 0, 0, 0, 1],
                  superior: [0, 0, 1, 0, -1, 0] };
  function setView(name) {
    const v = VIEWS[name], dist = radius / Math.sin(camera.fov * Math.PI / 360) * 1.05;
    camera.up.set(v[3], v[4], v[5]);
    camera.position.set(centre.x + v[0] * dist, centre.y + v[1] * dist, centre.z + v[2] * dist);
    camera.near = dist / 100; camera.far = dist * 100; camera.updateProjectionMatrix();
    controls.target.copy(centre); controls.update(); draw();
  }
  for (const b of document.querySelectorAll("button[data-view]"))
    b.addEventListener("click", function () { setView(this.dataset.view); });
  function resize() {
    const w = canvas.clientWidth || window.innerWidth, h = canvas.clientHeight || window.innerHeight;
    renderer.setSize(w, h, false); camera.aspect = w / h; camera.updateProjectionMatrix(); draw();
  }
  function draw() { renderer.render(scene, camera); }
  controls.addEventListener("change", draw);
  window.addEventListener("resize", resize);
  resize();
  setView("oblique");
  console.log("VIEWER_READY meshes=" + DATA.meshes.length + " points=" + DATA.points.length);
})();
</script>
</body>
</html>
"""
