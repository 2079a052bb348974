// vgiga viewer: load a TSDF, send it to this server's POST /detect, draw the answer.
// Frames and encodings (docs/api.md, proto/vgiga_proto/grid.py): metres, z up; voxel
// (i, j, k) centred at origin + (i + 0.5) * v; wire values (t + 1) / 2 with 0 for
// unobserved voxels, 0.5 the surface; grasp frame +z approach, fingers closing along y,
// reaching from z = 0 to z = FINGER_DEPTH.
import {
  AmbientLight, BoxGeometry, BufferAttribute, BufferGeometry, Color, DirectionalLight,
  DoubleSide, EdgesGeometry, Group, HemisphereLight, LineBasicMaterial, LineSegments,
  MarchingCubes, Matrix4, Mesh, MeshBasicMaterial, MeshLambertMaterial, OrbitControls,
  PerspectiveCamera, PlaneGeometry, Quaternion, Raycaster, Scene, Vector2, Vector3,
  WebGLRenderer,
} from "./vendor/three.min.js";

const R = 40;                       // grid resolution
const NVOX = R * R * R;
const VOXEL = 0.0075;               // default voxel size, m
const SIZE = R * VOXEL;             // workspace edge, 0.30 m
const TABLE_HEIGHT = 0.05;
const FINGER_DEPTH = 0.05;
const MAX_OPENING = 0.08;
const BACKGROUND = 0xf7f8fa;

const $ = (id) => document.getElementById(id);

// ---------------------------------------------------------------------------------------
// State the page exposes for scripts and the browser tests (read-only for them).
const state = {
  status: "loading",     // loading | idle | busy | ready | error
  error: null,
  mode: "single",        // single | compare | sweep | rounds
  volume: null,          // {grid: Float32Array (C order), name, source, cameras}
  views: [],             // View objects, in page order
  lastRequest: null,     // the JSON body of the last detect (what request.json downloads)
  lastResponse: null,
  sweep: null,           // [{temperature, grasps, distinct_centres, position_spread_mm, ...}]
  rounds: null,
  detects: 0,
};
window.vgigaViewer = state;

function setStatus(text, kind = "idle") {
  state.status = kind;
  state.error = kind === "error" ? text : null;
  const el = $("status");
  el.textContent = text;
  el.classList.toggle("error", kind === "error");
}

// ---------------------------------------------------------------------------------------
// Reading volumes.

/** A .npy file (version 1-3, little- or big-endian float32, C order, 40^3) to a grid. */
function parseNpy(buffer) {
  const bytes = new Uint8Array(buffer);
  const magic = [0x93, 0x4e, 0x55, 0x4d, 0x50, 0x59];
  if (bytes.length < 10 || magic.some((b, i) => bytes[i] !== b)) return null;
  const major = bytes[6];
  const view = new DataView(buffer);
  const headerLen = major === 1 ? view.getUint16(8, true) : view.getUint32(8, true);
  const start = major === 1 ? 10 : 12;
  const header = new TextDecoder("latin1").decode(bytes.subarray(start, start + headerLen));
  const descr = /'descr':\s*'([^']*)'/.exec(header);
  const fortran = /'fortran_order':\s*(True|False)/.exec(header);
  const shape = /'shape':\s*\(([^)]*)\)/.exec(header);
  if (!descr || !fortran || !shape) throw new Error(".npy header is not readable: " + header);
  const dims = shape[1].split(",").map((s) => s.trim()).filter((s) => s).map(Number);
  if (dims.length !== 3 || dims.some((d) => d !== R)) {
    throw new Error(`the .npy array has shape (${dims.join(", ")}); a TSDF is (40, 40, 40)`);
  }
  if (!["<f4", ">f4", "=f4"].includes(descr[1])) {
    throw new Error(`the .npy array's dtype is ${descr[1]}; a TSDF is float32 ('<f4')`);
  }
  if (fortran[1] === "True") throw new Error("the .npy array is in Fortran order; save it in C order");
  const offset = start + headerLen;
  if (buffer.byteLength - offset !== NVOX * 4) {
    throw new Error(`the .npy file has ${buffer.byteLength - offset} data bytes, not ${NVOX * 4}`);
  }
  const grid = new Float32Array(NVOX);
  const little = descr[1] !== ">f4";
  for (let n = 0; n < NVOX; n++) grid[n] = view.getFloat32(offset + 4 * n, little);
  return grid;
}

/** A .npy file or the raw 256000 little-endian float32 bytes to a checked grid. */
function readVolume(buffer) {
  let grid = parseNpy(buffer);
  if (grid === null) {
    if (buffer.byteLength !== NVOX * 4) {
      throw new Error(`not a .npy file and not ${NVOX * 4} raw float32 bytes ` +
                      `(${buffer.byteLength} bytes)`);
    }
    grid = new Float32Array(buffer.slice(0));
  }
  for (let n = 0; n < NVOX; n++) {
    const v = grid[n];
    if (!(v >= 0 && v <= 1)) {
      const i = Math.floor(n / (R * R)), j = Math.floor(n / R) % R, k = n % R;
      throw new Error(`voxel (${i}, ${j}, ${k}) is ${v}; wire values lie in [0, 1] ` +
                      "((t + 1) / 2, 0 = unobserved)");
    }
  }
  return grid;
}

function bytesToBase64(bytes) {
  let s = "";
  for (let n = 0; n < bytes.length; n += 0x8000) {
    s += String.fromCharCode.apply(null, bytes.subarray(n, n + 0x8000));
  }
  return btoa(s);
}

function base64ToBytes(text) {
  const s = atob(text);
  const out = new Uint8Array(s.length);
  for (let n = 0; n < s.length; n++) out[n] = s.charCodeAt(n);
  return out;
}

function gridToBase64(grid) {
  const le = new DataView(new ArrayBuffer(NVOX * 4));
  for (let n = 0; n < NVOX; n++) le.setFloat32(4 * n, grid[n], true);
  return bytesToBase64(new Uint8Array(le.buffer));
}

async function gunzip(bytes) {
  const stream = new Blob([bytes]).stream().pipeThrough(new DecompressionStream("gzip"));
  return await new Response(stream).arrayBuffer();
}

// ---------------------------------------------------------------------------------------
// Geometry.

/** The TSDF's 0.5 level set by marching cubes (three.js MarchingCubes), kept only in cells
 * whose eight corners were observed: unobserved voxels (0) are not "inside", so a surface
 * between them and observed free space would be an artefact of the encoding. */
function tsdfSurface(grid) {
  const P = R + 2;                                       // one voxel of padding per side
  const mc = new MarchingCubes(P, new MeshBasicMaterial(), false, false, 120000);
  mc.isolation = 0.5;
  const known = new Uint8Array(P * P * P);
  for (let z = 0; z < P; z++) {
    const k = Math.min(R - 1, Math.max(0, z - 1));
    for (let y = 0; y < P; y++) {
      const j = Math.min(R - 1, Math.max(0, y - 1));
      for (let x = 0; x < P; x++) {
        const i = Math.min(R - 1, Math.max(0, x - 1));
        const v = grid[(i * R + j) * R + k];
        const q = x + y * P + z * P * P;
        // Inside (t < 0) high: MarchingCubes' normals then point out of the objects.
        mc.field[q] = v > 0 ? 1 - v : 0;
        known[q] = v > 0 ? 1 : 0;
      }
    }
  }
  mc.update();
  const pos = mc.positionArray, nrm = mc.normalArray;
  const nTri = Math.floor(mc.count / 3);
  const outPos = [], outNrm = [];
  const half = P / 2;
  const cellOk = (cx, cy, cz) => {
    for (let dz = 0; dz < 2; dz++) for (let dy = 0; dy < 2; dy++) for (let dx = 0; dx < 2; dx++) {
      if (!known[(cx + dx) + (cy + dy) * P + (cz + dz) * P * P]) return false;
    }
    return true;
  };
  for (let t = 0; t < nTri; t++) {
    const o = 9 * t;
    const c = [0, 1, 2].map((a) => (pos[o + a] + pos[o + 3 + a] + pos[o + 6 + a]) / 3);
    const cell = c.map((l) => Math.min(P - 2, Math.max(0, Math.floor(l * half + half))));
    if (!cellOk(cell[0], cell[1], cell[2])) continue;
    for (let n = 0; n < 9; n++) {
      // local l = (x - P/2) / (P/2) at field point x = i + 1  ->  world (i + 0.5) * v
      outPos.push((pos[o + n] * half + half - 0.5) * VOXEL);
      outNrm.push(nrm[o + n]);
    }
  }
  const geom = new BufferGeometry();
  geom.setAttribute("position", new BufferAttribute(new Float32Array(outPos), 3));
  geom.setAttribute("normal", new BufferAttribute(new Float32Array(outNrm), 3));
  geom.computeBoundingSphere();
  mc.geometry.dispose();
  return geom;
}

/** Append an axis-aligned box (centre c, half extents h) transformed by m to arrays. */
function pushBox(m, c, h, color, pos, nrm, col) {
  const faces = [[0, 1], [0, -1], [1, 1], [1, -1], [2, 1], [2, -1]];
  const p = new Vector3(), n = new Vector3();
  const normalMatrix = new Matrix4().extractRotation(m);
  for (const [axis, sign] of faces) {
    const u = (axis + 1) % 3, w = (axis + 2) % 3;
    const corners = [[-1, -1], [1, -1], [1, 1], [-1, -1], [1, 1], [-1, 1]];
    for (const [a, b] of sign > 0 ? corners : corners.map(([x, y]) => [y, x])) {
      const v = [0, 0, 0];
      v[axis] = sign * h[axis];
      v[u] = a * h[u];
      v[w] = b * h[w];
      p.set(c[0] + v[0], c[1] + v[1], c[2] + v[2]).applyMatrix4(m);
      const d = [0, 0, 0];
      d[axis] = sign;
      n.set(d[0], d[1], d[2]).applyMatrix4(normalMatrix);
      pos.push(p.x, p.y, p.z);
      nrm.push(n.x, n.y, n.z);
      col.push(color.r, color.g, color.b);
    }
  }
}

const BOXES_PER_GRIPPER = 4;
const TRIS_PER_GRIPPER = BOXES_PER_GRIPPER * 12;

/** A parallel-jaw gripper in the grasp frame: two fingers at y = +-w/2 from z = 0 to
 * FINGER_DEPTH, the palm across them at z = 0, and the approach stem behind it. */
function pushGripper(m, width, color, pos, nrm, col, thick = 0.002) {
  const w = width == null ? MAX_OPENING : width;
  const d = FINGER_DEPTH;
  pushBox(m, [0, w / 2 + thick, d / 2], [thick, thick, d / 2], color, pos, nrm, col);
  pushBox(m, [0, -w / 2 - thick, d / 2], [thick, thick, d / 2], color, pos, nrm, col);
  pushBox(m, [0, 0, -thick], [thick, w / 2 + 2 * thick, thick], color, pos, nrm, col);
  pushBox(m, [0, 0, -0.02 - 2 * thick], [thick, thick, 0.02], color, pos, nrm, col);
}

function grasp_matrix(g) {
  const p = g.pose.position, q = g.pose.orientation;
  return new Matrix4().compose(new Vector3(p.x, p.y, p.z),
                               new Quaternion(q.x, q.y, q.z, q.w), new Vector3(1, 1, 1));
}

/** Quality to colour: red at `lo` (the request's min_quality), yellow, green at 1. */
function qualityColor(q, lo) {
  const stops = [[0xd7, 0x30, 0x27], [0xfd, 0xcc, 0x3c], [0x1a, 0x98, 0x50]];
  const t = Math.min(1, Math.max(0, (q - lo) / Math.max(1e-6, 1 - lo)));
  const s = t < 0.5 ? 0 : 1, f = t < 0.5 ? t * 2 : (t - 0.5) * 2;
  const a = stops[s], b = stops[s + 1];
  return new Color((a[0] + (b[0] - a[0]) * f) / 255, (a[1] + (b[1] - a[1]) * f) / 255,
                   (a[2] + (b[2] - a[2]) * f) / 255);
}

function workspaceObject(origin, voxel) {
  const g = new Group();
  const edge = R * voxel;
  const box = new LineSegments(new EdgesGeometry(new BoxGeometry(edge, edge, edge)),
                               new LineBasicMaterial({ color: 0x7a8591 }));
  box.position.set(origin[0] + edge / 2, origin[1] + edge / 2, origin[2] + edge / 2);
  g.add(box);
  const table = new Mesh(new PlaneGeometry(edge, edge),
                         new MeshLambertMaterial({ color: 0xb59a76, transparent: true,
                                                   opacity: 0.35, side: DoubleSide }));
  // a hair below the table top, so that the TSDF's own table surface draws over it
  table.position.set(origin[0] + edge / 2, origin[1] + edge / 2, origin[2] + TABLE_HEIGHT - 0.002);
  table.renderOrder = 1;
  g.add(table);
  return g;
}

/** Camera frusta from {T_world_cam (row-major 4x4, +z forward, y down), intrinsic}, each
 * reaching from the camera to the workspace's centre, so that its field of view shows on
 * the scene even when the camera itself is out of the picture. */
function cameraObject(cameras, centre) {
  const pts = [];
  for (const cam of cameras || []) {
    const m = new Matrix4().set(...cam.T_world_cam.flat());
    const k = cam.intrinsic;
    const eye = new Vector3(0, 0, 0).applyMatrix4(m);
    const depth = eye.distanceTo(centre);
    const corners = [[0, 0], [k.width, 0], [k.width, k.height], [0, k.height]].map(([u, v]) =>
      new Vector3((u - k.cx) / k.fx * depth, (v - k.cy) / k.fy * depth, depth).applyMatrix4(m));
    for (let n = 0; n < 4; n++) {
      pts.push(eye, corners[n], corners[n], corners[(n + 1) % 4]);
    }
    // a short line along the image's "up" (-y) marks which way is up
    pts.push(corners[0].clone().lerp(corners[1], 0.5),
             new Vector3(0, -k.cy / k.fy * depth * 1.4, depth).applyMatrix4(m));
  }
  const geom = new BufferGeometry().setFromPoints(pts);
  return new LineSegments(geom, new LineBasicMaterial({ color: 0x3366cc, transparent: true, opacity: 0.7 }));
}

function meshObject(mesh) {
  const v = new Float32Array(base64ToBytes(mesh.vertices).buffer);
  const f = new Uint32Array(new Int32Array(base64ToBytes(mesh.faces).buffer));
  const geom = new BufferGeometry();
  geom.setAttribute("position", new BufferAttribute(v, 3));
  geom.setIndex(new BufferAttribute(f, 1));
  geom.computeVertexNormals();
  return new Mesh(geom, new MeshLambertMaterial({ color: 0xe08a3c, transparent: true,
                                                  opacity: 0.6, side: DoubleSide }));
}

// ---------------------------------------------------------------------------------------
// One 3D view: canvas, scene, grasp list, timing.

class View {
  constructor(parent, title, { small = false } = {}) {
    this.el = document.createElement("div");
    this.el.className = "view" + (small ? " small" : "");
    this.titleEl = document.createElement("h3");
    this.titleEl.textContent = title;
    this.canvas = document.createElement("canvas");
    this.timingEl = document.createElement("div");
    this.timingEl.className = "timing";
    this.pickedEl = document.createElement("div");
    this.pickedEl.className = "picked-info";
    this.listEl = document.createElement("div");
    this.listEl.className = "grasps";
    this.el.append(this.titleEl, this.canvas, this.timingEl, this.pickedEl);
    if (!small) this.el.append(this.listEl);
    parent.append(this.el);

    this.renderer = new WebGLRenderer({ canvas: this.canvas, antialias: true,
                                        preserveDrawingBuffer: true });
    this.renderer.setPixelRatio(1);
    this.scene = new Scene();
    this.scene.background = new Color(BACKGROUND);
    this.scene.add(new HemisphereLight(0xffffff, 0x8a8070, 1.6));
    this.scene.add(new AmbientLight(0xffffff, 0.3));
    const sun = new DirectionalLight(0xffffff, 1.6);
    sun.position.set(0.6, -0.4, 1.0);
    this.scene.add(sun);
    this.camera = new PerspectiveCamera(35, 1, 0.01, 10);
    this.camera.up.set(0, 0, 1);
    // From the front right, above the table, the whole workspace cube in view.
    this.camera.position.set(0.15 + 0.34, 0.15 - 0.5, 0.1 + 0.4);
    this.controls = new OrbitControls(this.camera, this.canvas);
    this.controls.target.set(0.15, 0.15, 0.1);
    this.controls.update();
    this.controls.addEventListener("change", () => this.render());
    this.groups = {};
    for (const name of ["surface", "mesh", "workspace", "cameras", "grasps", "picked"]) {
      this.groups[name] = new Group();
      this.scene.add(this.groups[name]);
    }
    this.response = null;
    this.request = null;
    this.picked = -1;
    this.grippersDrawn = 0;
    this.onPick = null;
    this.canvas.addEventListener("click", (ev) => this.pickAt(ev));
    new ResizeObserver(() => this.resize()).observe(this.canvas);
    this.applyVisibility();
    this.resize();
  }

  resize() {
    const w = this.canvas.clientWidth, h = this.canvas.clientHeight;
    if (!w || !h) return;
    this.renderer.setSize(w, h, false);
    this.camera.aspect = w / h;
    this.camera.updateProjectionMatrix();
    this.render();
  }

  render() { this.renderer.render(this.scene, this.camera); }

  /** Look at the workspace (centred on `target`) from the front right, the cube in view. */
  frame(target) {
    const radius = SIZE * 0.75;
    const dir = new Vector3(0.34, -0.5, 0.4).normalize();
    const dist = radius / Math.sin((this.camera.fov * Math.PI) / 360) * 0.85;
    this.camera.position.copy(target).addScaledVector(dir, dist);
    this.controls.target.copy(target);
    this.controls.update();
  }

  clearGroup(name) {
    const g = this.groups[name];
    for (const child of [...g.children]) {
      g.remove(child);
      child.traverse((o) => { if (o.geometry && !o.userData.shared) o.geometry.dispose(); });
    }
  }

  /** Draw a volume: its surface (null until known: depth views are fused by the server)
   * and workspace in the grid's frame `volume.pose` (the pose of voxel (0, 0, 0)'s outer
   * corner in the frame the grasps come back in), and its cameras. */
  setVolume(volume, surface) {
    this.clearGroup("surface");
    this.clearGroup("workspace");
    this.clearGroup("cameras");
    const pose = volume.pose || new Matrix4();
    for (const name of ["surface", "workspace"]) {
      this.groups[name].matrixAutoUpdate = false;
      this.groups[name].matrix.copy(pose);
      this.groups[name].matrixWorldNeedsUpdate = true;
    }
    if (surface) {
      const m = new Mesh(surface, new MeshLambertMaterial({ color: 0xa9b1bb, side: DoubleSide }));
      m.userData.shared = true;
      this.groups.surface.add(m);
    }
    this.groups.workspace.add(workspaceObject([0, 0, 0], VOXEL));
    const centre = new Vector3(SIZE / 2, SIZE / 2, TABLE_HEIGHT).applyMatrix4(pose);
    if (volume.cameras && volume.cameras.length) {
      this.groups.cameras.add(cameraObject(volume.cameras, centre));
    }
    this.frame(new Vector3(SIZE / 2, SIZE / 2, SIZE / 3).applyMatrix4(pose));
    this.setResult(null, null);
  }

  setResult(request, response, { executed = -1 } = {}) {
    this.request = request;
    this.response = response;
    this.picked = -1;
    this.executed = executed;
    this.clearGroup("grasps");
    this.clearGroup("picked");
    this.clearGroup("mesh");
    this.grippersDrawn = 0;
    this.listEl.textContent = "";
    this.pickedEl.textContent = "";
    this.timingEl.textContent = "";
    if (!response) { this.render(); return; }
    const lo = request.min_quality ?? 0.5;
    const pos = [], nrm = [], col = [];
    for (const g of response.grasps) {
      pushGripper(grasp_matrix(g), g.width, qualityColor(g.quality, lo), pos, nrm, col);
    }
    if (response.grasps.length) {
      const geom = new BufferGeometry();
      geom.setAttribute("position", new BufferAttribute(new Float32Array(pos), 3));
      geom.setAttribute("normal", new BufferAttribute(new Float32Array(nrm), 3));
      geom.setAttribute("color", new BufferAttribute(new Float32Array(col), 3));
      this.gripperMesh = new Mesh(geom, new MeshLambertMaterial({ vertexColors: true,
                                                                 transparent: true,
                                                                 side: DoubleSide }));
      this.groups.grasps.add(this.gripperMesh);
    }
    this.grippersDrawn = pos.length / 3 / (TRIS_PER_GRIPPER * 3);
    if (response.mesh) this.groups.mesh.add(meshObject(response.mesh));
    this.showTiming();
    this.fillList(lo);
    if (executed >= 0) this.pick(executed);
    else this.render();
  }

  showTiming() {
    const t = this.response.timing_ms || {};
    const parts = Object.entries(t).filter(([k]) => k !== "total")
      .map(([k, v]) => `${k} ${v.toFixed(1)}`);
    const m = this.response.model;
    const rt = this.response._round_trip_ms;
    this.timingEl.textContent =
      `${m ? `${m.name} v${m.version}` : ""} · ${this.response.grasps.length} grasps · ` +
      (t.total != null ? `server ${t.total.toFixed(1)} ms` : "") +
      (rt != null ? ` · round trip ${rt.toFixed(0)} ms` : "") +
      (parts.length ? `\n(${parts.join(", ")} ms)` : "");
  }

  fillList(lo) {
    const table = document.createElement("table");
    table.innerHTML = "<thead><tr><th>#</th><th>quality</th><th>width mm</th>" +
      "<th>x, y, z mm</th><th>quaternion x, y, z, w</th><th>centre</th><th>sample</th>" +
      "</tr></thead>";
    const body = document.createElement("tbody");
    this.response.grasps.forEach((g, n) => {
      const tr = document.createElement("tr");
      const p = g.pose.position, q = g.pose.orientation;
      tr.innerHTML = `<td>${n + 1}${n === this.executed ? " ▶" : ""}</td>` +
        `<td><span class="swatch"></span> ${g.quality.toFixed(3)}</td>` +
        `<td>${g.width == null ? "-" : (g.width * 1000).toFixed(1)}</td>` +
        `<td>${[p.x, p.y, p.z].map((v) => (v * 1000).toFixed(1)).join(", ")}</td>` +
        `<td>${[q.x, q.y, q.z, q.w].map((v) => v.toFixed(3)).join(", ")}</td>` +
        `<td>${g.center ? g.center.join(",") : "-"}</td><td>${g.sample ?? "-"}</td>`;
      // CSSOM, not a style attribute: the page's CSP allows no inline styles.
      tr.querySelector(".swatch").style.background = "#" + qualityColor(g.quality, lo).getHexString();
      tr.addEventListener("click", () => this.pick(n));
      body.append(tr);
    });
    table.append(body);
    this.listEl.append(table);
    this.rows = [...body.children];
  }

  /** Highlight grasp n (its row, a thicker white gripper, the others faded). */
  pick(n) {
    if (!this.response || n < 0 || n >= this.response.grasps.length) return;
    this.picked = n;
    this.clearGroup("picked");
    const g = this.response.grasps[n];
    const pos = [], nrm = [], col = [];
    pushGripper(grasp_matrix(g), g.width, new Color(0x1f4fff), pos, nrm, col, 0.0032);
    const geom = new BufferGeometry();
    geom.setAttribute("position", new BufferAttribute(new Float32Array(pos), 3));
    geom.setAttribute("normal", new BufferAttribute(new Float32Array(nrm), 3));
    geom.setAttribute("color", new BufferAttribute(new Float32Array(col), 3));
    this.groups.picked.add(new Mesh(geom, new MeshLambertMaterial({ vertexColors: true,
                                                                      side: DoubleSide })));
    if (this.gripperMesh) this.gripperMesh.material.opacity = 0.35;
    (this.rows || []).forEach((r, k) => r.classList.toggle("picked", k === n));
    if (this.rows && this.rows[n]) this.rows[n].scrollIntoView({ block: "nearest" });
    const p = g.pose.position, q = g.pose.orientation;
    this.pickedEl.textContent =
      `grasp ${n + 1}${n === this.executed ? " (executed)" : ""}: quality ${g.quality.toFixed(3)}, ` +
      `width ${g.width == null ? "none (model predicts no width)" : (g.width * 1000).toFixed(1) + " mm"}, ` +
      `sample ${g.sample ?? "-"}\nposition (${[p.x, p.y, p.z].map((v) => v.toFixed(4)).join(", ")}) m\n` +
      `orientation xyzw (${[q.x, q.y, q.z, q.w].map((v) => v.toFixed(4)).join(", ")})`;
    this.render();
    if (this.onPick) this.onPick(n);
  }

  /** Canvas pixel (CSS px) of the middle of grasp n's first finger. */
  fingerOnScreen(n) {
    const g = this.response.grasps[n];
    const w = g.width == null ? MAX_OPENING : g.width;
    const p = new Vector3(0, w / 2 + 0.002, FINGER_DEPTH / 2).applyMatrix4(grasp_matrix(g))
      .project(this.camera);
    return [(p.x + 1) / 2 * this.canvas.clientWidth, (1 - p.y) / 2 * this.canvas.clientHeight];
  }

  pickAt(ev) {
    if (!this.gripperMesh || !this.groups.grasps.visible) return;
    const r = this.canvas.getBoundingClientRect();
    const ndc = new Vector2(((ev.clientX - r.left) / r.width) * 2 - 1,
                            -((ev.clientY - r.top) / r.height) * 2 + 1);
    const ray = new Raycaster();
    ray.setFromCamera(ndc, this.camera);
    const hit = ray.intersectObject(this.gripperMesh)[0];
    if (hit) this.pick(Math.floor(hit.faceIndex / TRIS_PER_GRIPPER));
  }

  applyVisibility() {
    const on = (id) => $(id).checked;
    this.groups.surface.visible = on("show-surface");
    this.groups.mesh.visible = on("show-mesh");
    this.groups.workspace.visible = on("show-workspace");
    this.groups.cameras.visible = on("show-cameras");
    this.groups.grasps.visible = on("show-grasps");
    this.groups.picked.visible = on("show-grasps");
    this.render();
  }

  /** Share of canvas pixels that differ from the background (for tests and sanity). */
  coverage() {
    this.render();
    const c = document.createElement("canvas");
    c.width = 96; c.height = 64;
    const ctx = c.getContext("2d");
    ctx.drawImage(this.canvas, 0, 0, c.width, c.height);
    const px = ctx.getImageData(0, 0, c.width, c.height).data;
    const b = [(BACKGROUND >> 16) & 255, (BACKGROUND >> 8) & 255, BACKGROUND & 255];
    let n = 0;
    for (let p = 0; p < px.length; p += 4) {
      if (Math.abs(px[p] - b[0]) + Math.abs(px[p + 1] - b[1]) + Math.abs(px[p + 2] - b[2]) > 24) n++;
    }
    return n / (c.width * c.height);
  }

  dispose() {
    this.controls.dispose();
    this.renderer.dispose();
    this.el.remove();
  }
}

// ---------------------------------------------------------------------------------------
// Page.

let surface = null;                      // the current volume's shared surface geometry
function layout(titles, opts = {}) {
  for (const v of state.views) v.dispose();
  state.views = titles.map((t) => new View($("views"), t, opts));
  if (state.volume) for (const v of state.views) v.setVolume(state.volume, surface);
  $("sweep-table").textContent = "";
}

/** The volume's grid is known (loaded, or fused by the server): its surface and facts. */
function setGrid(grid) {
  const vol = state.volume;
  vol.grid = grid;
  if (surface) surface.dispose();
  surface = tsdfSurface(grid);
  let observed = 0;
  for (let n = 0; n < NVOX; n++) if (grid[n] > 0) observed++;
  vol.observed = observed;
  $("volume-info").textContent = `${vol.name}: ${observed} observed voxels, surface ` +
    `${surface.getAttribute("position").count / 3} triangles` + (vol.about ? `\n${vol.about}` : "");
}

/** A new volume: a TSDF grid, or (grid null) depth views the server will fuse. */
function setVolume(grid, name, extra = {}) {
  state.volume = { grid: null, name, cameras: extra.cameras || [], about: extra.about,
                   views: extra.views || null, pose: extra.pose || null };
  if (surface) surface.dispose();
  surface = null;
  if (grid) setGrid(grid);
  else $("volume-info").textContent = `${name}` + (extra.about ? `\n${extra.about}` : "");
  $("download-request").disabled = true;
  $("download-response").disabled = true;
}

function intField(id, lo, hi) {
  const v = Number($(id).value);
  if (!Number.isInteger(v) || v < lo || v > hi) throw new Error(`${id}: must be an integer in ${lo}..${hi}, got ${$(id).value}`);
  return v;
}

function numField(id, lo, hi) {
  const v = Number($(id).value);
  if ($(id).value === "" || !Number.isFinite(v) || v < lo || v > hi) throw new Error(`${id}: must be a number in [${lo}, ${hi}], got ${$(id).value}`);
  return v;
}

/** The request's fields as chosen on the page (overrides on top). */
function requestFields(overrides = {}) {
  const f = {
    model: $("model").value,
    num_samples: intField("num_samples", 1, 64),
    temperature: numField("temperature", 0, 5),
    min_quality: numField("min_quality", 0, 1),
    max_grasps: intField("max_grasps", 1, 1024),
    seed: intField("seed", 0, Number.MAX_SAFE_INTEGER),
    include_mesh: $("include_mesh").checked,
  };
  if ($("version").value) f.version = Number($("version").value);
  return Object.assign(f, overrides);
}

async function detect(fields) {
  const vol = state.volume;
  if (!vol) throw new Error("load a volume first (an example, a file, depth views or a round)");
  const body = vol.views
    ? Object.assign({ views: vol.views.views, workspace: vol.views.workspace,
                      frame: vol.views.frame, include_tsdf: vol.grid === null }, fields)
    : Object.assign({ tsdf: { shape: [R, R, R], dtype: "float32",
                              data: gridToBase64(vol.grid) } }, fields);
  if (body.version == null) delete body.version;
  const t0 = performance.now();
  const resp = await fetch("detect", { method: "POST", body: JSON.stringify(body),
                                       headers: { "Content-Type": "application/json" } });
  const out = await resp.json();
  if (!resp.ok) {
    const e = out.error || {};
    throw new Error(`detect answered ${resp.status}: ${e.message || JSON.stringify(out)}`);
  }
  state.detects++;
  Object.defineProperty(out, "_round_trip_ms", { value: performance.now() - t0, enumerable: false });
  if (vol.views && vol.grid === null && out.tsdf) {
    // The first detect on depth views asked for the fused grid: draw its surface now.
    setGrid(readVolume(base64ToBytes(out.tsdf.data).buffer));
    for (const v of state.views) v.setVolume(vol, surface);
  }
  return { request: body, response: out };
}

function viewTitle(fields) {
  return `${fields.model}${fields.version ? ` v${fields.version}` : " (latest)"}` +
    ` · T ${fields.temperature} · n ${fields.num_samples} · seed ${fields.seed}`;
}

async function run(label, job) {
  setStatus(label + " ...", "busy");
  try {
    await job();
    setStatus(label + ": done", "ready");
  } catch (err) {
    setStatus(err.message || String(err), "error");
  }
}

function remember(request, response) {
  state.lastRequest = request;
  state.lastResponse = response;
  $("download-request").disabled = false;
  $("download-response").disabled = false;
}

async function detectSingle() {
  const fields = requestFields();
  state.mode = "single";
  layout([viewTitle(fields)]);
  const { request, response } = await detect(fields);
  state.views[0].setResult(request, response);
  remember(request, response);
}

async function compareVersions() {
  const a = requestFields();
  const b = requestFields({ model: $("model-b").value });
  delete b.version;
  if ($("version-b").value) b.version = Number($("version-b").value);
  state.mode = "compare";
  layout(["A: " + viewTitle(a), "B: " + viewTitle(b)]);
  const ra = await detect(a);
  const rb = await detect(b);
  state.views[0].setResult(ra.request, ra.response);
  state.views[1].setResult(rb.request, rb.response);
  linkCameras(state.views);
  remember(ra.request, ra.response);
  state.compare = [ra.response, rb.response];
  spreadTable("version", [[`A: ${ra.response.model.name} v${ra.response.model.version}`, spread(ra.response.grasps)],
                          [`B: ${rb.response.model.name} v${rb.response.model.version}`, spread(rb.response.grasps)]]);
}

/** Orbiting one view moves the others the same way (same volume, same viewpoint). */
function linkCameras(views) {
  for (const v of views) {
    v.controls.addEventListener("change", () => {
      for (const o of views) {
        if (o === v || o.camera.position.equals(v.camera.position)) continue;
        o.camera.position.copy(v.camera.position);
        o.controls.target.copy(v.controls.target);
        o.controls.update();
      }
    });
  }
}

/** How far the returned grasps spread: positions (RMS to their mean, mm), approach
 * directions (mean angle to their mean direction, degrees), distinct centre voxels. */
function spread(grasps) {
  const n = grasps.length;
  if (!n) return { grasps: 0, distinct_centres: 0, position_spread_mm: 0, approach_spread_deg: 0 };
  const mean = new Vector3(), dir = new Vector3();
  const dirs = grasps.map((g) => new Vector3(0, 0, 1).applyQuaternion(
    new Quaternion(g.pose.orientation.x, g.pose.orientation.y, g.pose.orientation.z, g.pose.orientation.w)));
  grasps.forEach((g, k) => { mean.add(new Vector3(g.pose.position.x, g.pose.position.y, g.pose.position.z)); dir.add(dirs[k]); });
  mean.divideScalar(n);
  let ss = 0;
  for (const g of grasps) ss += mean.distanceToSquared(new Vector3(g.pose.position.x, g.pose.position.y, g.pose.position.z));
  const md = dir.lengthSq() > 1e-12 ? dir.normalize() : new Vector3(0, 0, 1);
  let ang = 0;
  for (const d of dirs) ang += Math.acos(Math.min(1, Math.max(-1, d.dot(md))));
  return {
    grasps: n,
    distinct_centres: new Set(grasps.map((g) => (g.center || []).join(","))).size,
    position_spread_mm: Math.sqrt(ss / n) * 1000,
    approach_spread_deg: (ang / n) * 180 / Math.PI,
    mean_quality: grasps.reduce((s, g) => s + g.quality, 0) / n,
  };
}

async function temperatureSweep() {
  const temps = $("sweep-temps").value.split(",").map((s) => s.trim()).filter((s) => s)
    .map(Number);
  if (!temps.length || temps.some((t) => !Number.isFinite(t) || t < 0 || t > 5)) {
    throw new Error(`sweep temperatures: a comma-separated list of numbers in [0, 5], got "${$("sweep-temps").value}"`);
  }
  if (temps.length > 8) throw new Error("sweep temperatures: at most 8");
  state.mode = "sweep";
  const base = requestFields();
  layout(temps.map((t) => viewTitle(Object.assign({}, base, { temperature: t }))), { small: true });
  state.sweep = [];
  for (let k = 0; k < temps.length; k++) {
    const { request, response } = await detect(Object.assign({}, base, { temperature: temps[k] }));
    state.views[k].setResult(request, response);
    state.sweep.push(Object.assign({ temperature: temps[k] }, spread(response.grasps)));
    if (k === 0) remember(request, response);
  }
  linkCameras(state.views);
  spreadTable("temperature", state.sweep.map((s) => [s.temperature, s]));
  $("sweep-table").append(spreadChart(state.sweep));
}

/** The spread figures of several answers, one row each ([label, spread] pairs). */
function spreadTable(what, rows) {
  const body = rows.map(([label, s]) => `<tr><td>${label}</td><td>${s.grasps}</td>` +
    `<td>${s.distinct_centres}</td><td>${s.position_spread_mm.toFixed(1)}</td>` +
    `<td>${s.approach_spread_deg.toFixed(1)}</td><td>${s.grasps ? s.mean_quality.toFixed(3) : "-"}</td></tr>`);
  $("sweep-table").innerHTML = `<table><thead><tr><th>${what}</th><th>grasps</th>` +
    "<th>distinct centres</th><th>position spread mm (RMS)</th><th>approach spread deg (mean)</th>" +
    `<th>mean quality</th></tr></thead><tbody>${body.join("")}</tbody></table>`;
}

const SPREAD_SERIES = [["distinct_centres", "distinct centres", "#1f77b4"],
                       ["position_spread_mm", "position spread", "#2ca02c"],
                       ["approach_spread_deg", "approach spread", "#d62728"],
                       ["grasps", "grasps", "#7f7f7f"]];

/** The sweep's spread figures against temperature, each scaled to its own maximum. */
function spreadChart(sweep) {
  const NS = "http://www.w3.org/2000/svg";
  const W = 680, H = 170, L = 36, B = 24, T = 10, Rm = 220;
  const el = (name, attrs, text) => {
    const e = document.createElementNS(NS, name);
    for (const [k, v] of Object.entries(attrs)) e.setAttribute(k, String(v));
    if (text != null) e.textContent = text;
    return e;
  };
  const svg = el("svg", { width: W, height: H, viewBox: `0 0 ${W} ${H}`, class: "spread-chart" });
  const temps = sweep.map((s) => s.temperature);
  const t0 = Math.min(...temps), t1 = Math.max(...temps);
  const x = (t) => L + (t1 > t0 ? (t - t0) / (t1 - t0) : 0.5) * (W - L - Rm);
  const y = (f) => H - B - f * (H - B - T);
  svg.append(el("line", { x1: L, y1: y(0), x2: W - Rm, y2: y(0), stroke: "#999" }),
             el("line", { x1: L, y1: y(0), x2: L, y2: y(1), stroke: "#999" }),
             el("text", { x: L - 4, y: y(1) + 4, "text-anchor": "end", "font-size": 10 }, "max"),
             el("text", { x: (L + W - Rm) / 2, y: H - 4, "text-anchor": "middle", "font-size": 11 },
                "temperature"));
  for (const t of temps) {
    svg.append(el("text", { x: x(t), y: y(0) + 12, "text-anchor": "middle", "font-size": 10 }, String(t)));
  }
  SPREAD_SERIES.forEach(([key, label, colour], n) => {
    const top = Math.max(...sweep.map((s) => s[key]), 1e-9);
    const pts = sweep.map((s) => `${x(s.temperature).toFixed(1)},${y(s[key] / top).toFixed(1)}`);
    svg.append(el("polyline", { points: pts.join(" "), fill: "none", stroke: colour,
                                "stroke-width": 2, "data-series": key }));
    svg.append(el("text", { x: W - Rm + 10, y: T + 12 + 16 * n, fill: colour, "font-size": 11 },
                  `${label} (max ${top.toFixed(key === "grasps" || key === "distinct_centres" ? 0 : 1)})`));
  });
  return svg;
}

function download(name, obj) {
  const url = URL.createObjectURL(new Blob([JSON.stringify(obj, null, 1)], { type: "application/json" }));
  const a = document.createElement("a");
  a.href = url;
  a.download = name;
  document.body.append(a);
  a.click();
  a.remove();
  setTimeout(() => URL.revokeObjectURL(url), 1000);
}

// --- models ------------------------------------------------------------------------------

let models = null;

function fillVersions(modelSel, versionSel, want) {
  versionSel.textContent = "";
  const m = models.models.find((x) => x.name === modelSel.value);
  versionSel.add(new Option(`latest (${m ? m.latest_version : "?"})`, ""));
  for (const v of m ? m.versions : []) versionSel.add(new Option(String(v.version), String(v.version)));
  if (want != null && [...versionSel.options].some((o) => o.value === String(want))) versionSel.value = String(want);
}

async function loadModels(params) {
  const resp = await fetch("models");
  if (!resp.ok) throw new Error(`GET /models answered ${resp.status}`);
  models = await resp.json();
  for (const sel of [$("model"), $("model-b")]) {
    sel.textContent = "";
    for (const m of models.models) sel.add(new Option(m.name + (m.is_default ? " (default)" : ""), m.name));
    sel.value = models.default_model || (models.models[0] || {}).name || "";
  }
  if (params.get("model")) $("model").value = params.get("model");
  fillVersions($("model"), $("version"), params.get("version"));
  const [mb, vb] = (params.get("compare") || "").split(":");
  if (mb) $("model-b").value = mb;
  // Version B defaults to another version of the same model when there is one.
  const m = models.models.find((x) => x.name === $("model-b").value);
  const other = m && m.versions.length > 1 ? m.versions[m.versions.length - 2].version : null;
  fillVersions($("model-b"), $("version-b"), vb || other);
}

// --- examples and files ------------------------------------------------------------------

let examples = [];

async function loadExamples() {
  const resp = await fetch("viewer/examples");
  if (!resp.ok) throw new Error(`GET /viewer/examples answered ${resp.status}`);
  examples = (await resp.json()).examples;
  for (const e of examples) $("example").add(new Option(`${e.name}: ${e.kind}, seed ${e.seed}`, e.name));
}

async function openExample(name) {
  const e = examples.find((x) => x.name === name);
  if (!e) throw new Error(`no example ${JSON.stringify(name)} (known: ${examples.map((x) => x.name).join(", ")})`);
  const resp = await fetch(`viewer/examples/${encodeURIComponent(name)}.npy`);
  if (!resp.ok) throw new Error(`example ${name}: ${resp.status}`);
  $("example").value = name;
  setVolume(readVolume(await resp.arrayBuffer()), `example ${name}`,
            { cameras: e.cameras, about: `${e.about}\n${e.command}` });
  hideRounds();
}

async function openFile(file) {
  const grid = readVolume(await file.arrayBuffer());
  setVolume(grid, file.name);
  $("example").value = "";
  hideRounds();
}

// --- depth views --------------------------------------------------------------------------

function poseMatrix(p, what) {
  const q = p && p.orientation, t = p && p.position;
  if (!q || !t || [t.x, t.y, t.z, q.x, q.y, q.z, q.w].some((v) => typeof v !== "number")) {
    throw new Error(`${what}: a pose is {"position": {x, y, z}, "orientation": {x, y, z, w}}`);
  }
  return new Matrix4().compose(new Vector3(t.x, t.y, t.z), new Quaternion(q.x, q.y, q.z, q.w),
                               new Vector3(1, 1, 1));
}

/** Width, height and bit depth of a PNG file (its IHDR chunk). */
function pngSize(bytes, name) {
  const sig = [0x89, 0x50, 0x4e, 0x47, 0x0d, 0x0a, 0x1a, 0x0a];
  if (bytes.length < 26 || sig.some((b, i) => bytes[i] !== b)) throw new Error(`${name} is not a PNG file`);
  const dv = new DataView(bytes.buffer, bytes.byteOffset);
  return { width: dv.getUint32(16), height: dv.getUint32(20), bits: bytes[24], colour: bytes[25] };
}

/** Depth views from files: 16-bit depth PNGs (sorted by name, one view each), one
 * workspace.json, a camera_pose*.json per view and intrinsics*.json (one for all views or
 * one per view), as in client/examples/depth/ (docs/api.md, "Detect from depth"). */
async function openDepthViews(files) {
  const byName = [...files].sort((a, b) => a.name.localeCompare(b.name));
  const pngs = byName.filter((f) => f.name.toLowerCase().endsWith(".png"));
  const json = async (f) => {
    try { return JSON.parse(await f.text()); } catch (e) { throw new Error(`${f.name}: not JSON (${e.message})`); }
  };
  const pick = (word) => byName.filter((f) => f.name.toLowerCase().endsWith(".json") && f.name.includes(word));
  const intr = await Promise.all(pick("intrinsics").map(json));
  const poses = await Promise.all(pick("camera_pose").map(json));
  const ws = await Promise.all(pick("workspace").map(json));
  if (!pngs.length) throw new Error("depth views: choose the depth PNG(s) with their JSON files");
  if (ws.length !== 1) throw new Error(`depth views: one workspace.json is needed, got ${ws.length}`);
  if (poses.length !== pngs.length) throw new Error(`depth views: ${pngs.length} depth PNG(s) need as many camera_pose*.json, got ${poses.length}`);
  if (intr.length !== 1 && intr.length !== pngs.length) throw new Error(`depth views: one intrinsics.json for all views or one per view, got ${intr.length}`);
  const scale = numField("depth-scale", 1e-9, 1);
  const views = [], cameras = [];
  for (let n = 0; n < pngs.length; n++) {
    const bytes = new Uint8Array(await pngs[n].arrayBuffer());
    const size = pngSize(bytes, pngs[n].name);
    const k = intr.length === 1 ? intr[0] : intr[n];
    if (size.bits !== 16 || size.colour !== 0) throw new Error(`${pngs[n].name}: a depth PNG is 16-bit greyscale, this one has ${size.bits} bits, colour type ${size.colour}`);
    if (k.width !== size.width || k.height !== size.height) throw new Error(`${pngs[n].name} is ${size.width} x ${size.height}, its intrinsics say ${k.width} x ${k.height}`);
    views.push({ depth: { shape: [size.height, size.width], dtype: "uint16", encoding: "png",
                          data: bytesToBase64(bytes) },
                 depth_scale: scale, intrinsics: k, camera_pose: poses[n] });
    const m = poseMatrix(poses[n], `camera pose of ${pngs[n].name}`).transpose().elements;
    cameras.push({ T_world_cam: [0, 1, 2, 3].map((r) => m.slice(4 * r, 4 * r + 4)), intrinsic: k });
  }
  const pose = poseMatrix(ws[0], "workspace.json");
  setVolume(null, `${pngs.length} depth view(s): ${pngs.map((f) => f.name).join(", ")}`,
            { views: { views, workspace: ws[0], frame: "base" }, cameras, pose,
              about: "the server fuses the views; grasps, cameras and the workspace are in the frame of the poses (\"base\")" });
  $("example").value = "";
  hideRounds();
}

// --- evaluation rounds ---------------------------------------------------------------------

function hideRounds() { state.rounds = null; $("rounds").hidden = true; }

/** One or more round files of `vgiga evaluate` (viewer/<model>/<seed>-<round>.json). */
async function openRounds(files) {
  const steps = [];
  let first = null;
  for (const file of files) {
    const doc = JSON.parse(await file.text());
    if (doc.format !== "vgiga-viewer-rounds/1" || !Array.isArray(doc.rounds)) {
      throw new Error(`${file.name} is not a round file of vgiga evaluate (format vgiga-viewer-rounds/1)`);
    }
    first = first || doc;
    for (const r of doc.rounds) {
      r.steps.forEach((s, k) => steps.push({ doc, round: r, step: k, data: s }));
    }
  }
  if (!steps.length) throw new Error("the round files hold no detect step");
  state.rounds = { steps, at: -1 };
  const sel = $("round-step");
  sel.textContent = "";
  steps.forEach((s, n) => sel.add(new Option(
    `${s.round.label || s.round.model.name} seed ${s.round.seed} round ${s.round.round} ` +
    `step ${s.step + 1}: ${s.data.outcome}`, String(n))));
  $("rounds").hidden = false;
  await showRoundStep(0);
}

async function showRoundStep(n) {
  const r = state.rounds;
  if (!r || n < 0 || n >= r.steps.length) return;
  r.at = n;
  $("round-step").value = String(n);
  const { doc, round, step, data } = r.steps[n];
  const raw = data.tsdf.encoding === "gzip+base64" ? await gunzip(base64ToBytes(data.tsdf.data))
    : base64ToBytes(data.tsdf.data).buffer;
  const model = `${round.model.name}${round.model.version ? ` v${round.model.version}` : ""}`;
  setVolume(readVolume(raw), `${model}, ${doc.scene} seed ${round.seed} round ${round.round} ` +
            `step ${step + 1} of ${round.steps.length}`, { cameras: doc.cameras });
  state.mode = "rounds";
  layout([`${model}: what detect saw and answered`]);
  const response = { grasps: data.grasps, model: round.model, timing_ms: data.timing_ms || {} };
  const request = Object.assign({ model: round.model.name }, doc.request);
  state.views[0].setResult(request, response, { executed: data.executed ?? -1 });
  const ex = data.executed != null ? `grasp ${data.executed + 1} executed` : "no grasp executed";
  $("round-info").textContent = `${ex}: ${data.outcome}\nround: ${round.outcome || round.end}`;
}

// --- wiring ----------------------------------------------------------------------------------

function applyParams(params) {
  for (const id of ["num_samples", "temperature", "min_quality", "max_grasps", "seed"]) {
    if (params.get(id) != null) $(id).value = params.get(id);
  }
  if (params.get("include_mesh") != null) $("include_mesh").checked = ["1", "true"].includes(params.get("include_mesh"));
  if (params.get("temperatures")) $("sweep-temps").value = params.get("temperatures");
}

async function main() {
  const params = new URLSearchParams(location.search);
  layout(["no volume yet: choose an example or a file"]);
  await loadModels(params);
  await loadExamples();
  applyParams(params);

  $("model").addEventListener("change", () => fillVersions($("model"), $("version")));
  $("model-b").addEventListener("change", () => fillVersions($("model-b"), $("version-b")));
  $("example").addEventListener("change", () => {
    if ($("example").value) run(`example ${$("example").value}`, async () => { await openExample($("example").value); await detectSingle(); });
  });
  $("upload").addEventListener("change", () => {
    const f = $("upload").files[0];
    if (f) run(`file ${f.name}`, async () => { await openFile(f); await detectSingle(); });
  });
  $("depth-files").addEventListener("change", () => {
    const fs = [...$("depth-files").files];
    if (fs.length) run("depth views", async () => { await openDepthViews(fs); await detectSingle(); });
  });
  $("rounds-file").addEventListener("change", () => {
    const fs = [...$("rounds-file").files];
    if (fs.length) run(`rounds ${fs.map((f) => f.name).join(", ")}`, () => openRounds(fs));
  });
  $("round-prev").addEventListener("click", () => run("round", () => showRoundStep(state.rounds.at - 1)));
  $("round-next").addEventListener("click", () => run("round", () => showRoundStep(state.rounds.at + 1)));
  $("round-step").addEventListener("change", () => run("round", () => showRoundStep(Number($("round-step").value))));
  $("detect").addEventListener("click", () => run("detect", detectSingle));
  $("compare").addEventListener("click", () => run("compare", compareVersions));
  $("sweep").addEventListener("click", () => run("temperature sweep", temperatureSweep));
  $("download-request").addEventListener("click", () => download("request.json", state.lastRequest));
  $("download-response").addEventListener("click", () => download("response.json", state.lastResponse));
  for (const id of ["show-surface", "show-mesh", "show-workspace", "show-cameras", "show-grasps"]) {
    $(id).addEventListener("change", () => state.views.forEach((v) => v.applyVisibility()));
  }
  $("min_quality").addEventListener("change", () => { $("legend-lo").textContent = $("min_quality").value; });
  $("legend-lo").textContent = $("min_quality").value;

  const name = params.get("example");
  if (name) {
    await run(`example ${name}`, async () => {
      await openExample(name);
      if (params.get("compare")) await compareVersions();
      else if (params.get("temperatures")) await temperatureSweep();
      else await detectSingle();
    });
  } else {
    setStatus("ready: choose an example, a TSDF file or an evaluation rounds file", "idle");
  }
}

main().catch((err) => setStatus(err.message || String(err), "error"));
