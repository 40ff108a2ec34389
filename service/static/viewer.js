// The 3-D view: a mesh (or point cloud) coloured per vertex, orbit / pan / zoom, a head
// light, optional direction glyphs, and the original texture.
import * as THREE from 'three';
import { OrbitControls } from 'three/addons/OrbitControls.js';

export class Viewer {
  /** @param {HTMLCanvasElement} canvas */
  constructor(canvas) {
    this.canvas = canvas;
    this.renderer = new THREE.WebGLRenderer({ canvas, antialias: true, preserveDrawingBuffer: true });
    this.renderer.setPixelRatio(Math.min(window.devicePixelRatio || 1, 2));
    this.scene = new THREE.Scene();
    this.scene.background = new THREE.Color(0xffffff);
    this.camera = new THREE.PerspectiveCamera(35, 1, 0.01, 1000);
    this.scene.add(this.camera);
    this.scene.add(new THREE.HemisphereLight(0xffffff, 0x444444, 1.2));
    const head = new THREE.DirectionalLight(0xffffff, 1.6);
    head.position.set(0.3, 0.4, 1);
    this.camera.add(head); // a head light: what faces the viewer is lit
    this.controls = new OrbitControls(this.camera, canvas);
    this.controls.enableDamping = true;
    this.controls.listenToKeyEvents(canvas); // arrows pan, shift+arrows orbit
    canvas.addEventListener('keydown', (event) => this.key(event));
    this.object = null;
    this.glyphs = null;
    this.frames = 0;
    new ResizeObserver(() => this.resize()).observe(canvas);
    this.resize();
    const loop = () => {
      this.controls.update();
      this.renderer.render(this.scene, this.camera);
      this.frames++;
      requestAnimationFrame(loop);
    };
    loop();
  }

  resize() {
    const { clientWidth: w, clientHeight: h } = this.canvas;
    if (!w || !h) return;
    this.renderer.setSize(w, h, false);
    this.camera.aspect = w / h;
    this.camera.updateProjectionMatrix();
  }

  key(event) { // + and - zoom (OrbitControls: arrows pan, shift+arrows orbit)
    if (event.key === '+' || event.key === '=') this.zoom(0.85);
    else if (event.key === '-') this.zoom(1 / 0.85);
    else return;
    event.preventDefault();
  }

  zoom(factor) {
    const offset = this.camera.position.clone().sub(this.controls.target).multiplyScalar(factor);
    this.camera.position.copy(this.controls.target).add(offset);
  }

  /**
   * Show a mesh or point cloud.
   * @param {{positions: Float32Array, normals: Float32Array|null, faces: Uint32Array|null,
   *          spacing: number}} shape
   */
  show(shape) {
    this.clear();
    const geometry = new THREE.BufferGeometry();
    geometry.setAttribute('position', new THREE.BufferAttribute(shape.positions, 3));
    geometry.setAttribute('color', new THREE.BufferAttribute(new Float32Array(shape.positions.length), 3));
    if (shape.faces) {
      geometry.setIndex(new THREE.BufferAttribute(shape.faces, 1));
      if (shape.normals) geometry.setAttribute('normal', new THREE.BufferAttribute(shape.normals, 3));
      else geometry.computeVertexNormals();
      // Lambert: lit per vertex-interpolated normal at a fraction of a PBR shader's cost
      const material = new THREE.MeshLambertMaterial({ vertexColors: true, side: THREE.DoubleSide });
      this.object = new THREE.Mesh(geometry, material);
    } else {
      // discs two spacings wide in the model's units (three.js scales a point's size by
      // half the canvas height over the depth: divide by tan(fov / 2) to get model units)
      const size = 2 * shape.spacing / Math.tan(THREE.MathUtils.degToRad(this.camera.fov / 2));
      const material = new THREE.PointsMaterial({ vertexColors: true, size, sizeAttenuation: true,
                                                  map: disc(), alphaTest: 0.5 });
      this.object = new THREE.Points(geometry, material);
    }
    this.shape = shape;
    this.scene.add(this.object);
    this.frame(geometry);
  }

  frame(geometry) {
    geometry.computeBoundingSphere();
    const { center, radius } = geometry.boundingSphere;
    this.controls.target.copy(center);
    const distance = radius / Math.sin(THREE.MathUtils.degToRad(this.camera.fov / 2)) * 1.05;
    // the pictures' rule (pymeshlab_filters.render.view_matrix): along the axis of least
    // extent, from the side most normals face, +y up unless that is the axis (then +z)
    const { towards, up } = viewAxes(this.shape.positions, this.shape.normals, this.shape.faces);
    this.camera.up.copy(up);
    this.camera.position.copy(center).add(towards.clone().multiplyScalar(distance));
    this.camera.near = distance / 100;
    this.camera.far = distance * 10;
    this.camera.updateProjectionMatrix();
    this.controls.update();
  }

  /** @param {Float32Array} rgb linear RGB, 3 numbers a vertex */
  setColors(rgb) {
    if (!this.object) return;
    this.useTexture(null);
    const attribute = this.object.geometry.getAttribute('color');
    attribute.array.set(rgb);
    attribute.needsUpdate = true;
  }

  /**
   * Show the original texture instead of the colours (a mesh with per-corner UVs).
   * @param {THREE.Texture|null} texture
   * @param {Float32Array|null} texcoords 6 numbers a triangle
   */
  useTexture(texture, texcoords = null) {
    if (this.textured) { this.scene.remove(this.textured); this.textured.geometry.dispose(); this.textured = null; }
    if (!texture || !this.object || !this.shape.faces) { if (this.object) this.object.visible = true; return; }
    // one vertex per corner: UVs are per corner in a PLY
    const geometry = this.object.geometry.toNonIndexed();
    geometry.setAttribute('uv', new THREE.BufferAttribute(texcoords, 2));
    geometry.deleteAttribute('color');
    this.textured = new THREE.Mesh(geometry, new THREE.MeshStandardMaterial({
      map: texture, roughness: 0.85, metalness: 0, side: THREE.DoubleSide }));
    this.object.visible = false;
    this.scene.add(this.textured);
  }

  /**
   * Short line glyphs along the direction of the variation.
   * @param {Float32Array|null} directions 3 numbers a vertex (unit), or null to hide them
   * @param {number} length in the model's units
   */
  setGlyphs(directions, length) {
    if (this.glyphs) { this.scene.remove(this.glyphs); this.glyphs.geometry.dispose(); this.glyphs = null; }
    if (!directions || !this.shape) return;
    const n = this.shape.positions.length / 3;
    const every = Math.max(1, Math.floor(n / 20000)); // at most 20k glyphs
    const lines = new Float32Array(Math.ceil(n / every) * 6);
    let at = 0;
    for (let i = 0; i < n; i += every) {
      for (let c = 0; c < 3; c++) {
        const p = this.shape.positions[3 * i + c];
        const d = directions[3 * i + c] * length / 2;
        lines[at + c] = p - d;
        lines[at + 3 + c] = p + d;
      }
      at += 6;
    }
    const geometry = new THREE.BufferGeometry();
    geometry.setAttribute('position', new THREE.BufferAttribute(lines.subarray(0, at), 3));
    this.glyphs = new THREE.LineSegments(geometry, new THREE.LineBasicMaterial({ color: 0xd62728 }));
    this.scene.add(this.glyphs);
  }

  /**
   * Polylines drawn over the surface (the sharp features' lines).
   * @param {Float32Array|null} positions 3 numbers a line vertex, or null to hide them
   * @param {Uint32Array|null} edges 2 indices an edge
   */
  setLines(positions, edges) {
    if (this.lines) { this.scene.remove(this.lines); this.lines.geometry.dispose(); this.lines = null; }
    if (!positions || !edges || !edges.length) return;
    const geometry = new THREE.BufferGeometry();
    geometry.setAttribute('position', new THREE.BufferAttribute(positions, 3));
    geometry.setIndex(new THREE.BufferAttribute(edges, 1));
    this.lines = new THREE.LineSegments(geometry, new THREE.LineBasicMaterial({ color: 0x111111, depthTest: false }));
    this.lines.renderOrder = 1; // over the surface, as a drawing's lines
    this.scene.add(this.lines);
  }

  clear() {
    this.setLines(null, null);
    this.useTexture(null);
    this.setGlyphs(null, 0);
    if (this.object) {
      this.scene.remove(this.object);
      this.object.geometry.dispose();
      this.object.material.dispose();
      this.object = null;
    }
  }
}

/** A white disc on transparent, to draw points round. */
/** The axis of least extent (principal components: the eigenvector of the smallest
 * eigenvalue of the covariance, by Jacobi rotations) of the points, or with faces of the
 * surface (centroids weighted by area), turned towards the side most normals face, and the
 * up vector: as ``view_matrix("auto")`` in render.py. */
export function viewAxes(positions, normals, faces = null) {
  const n = positions.length / 3;
  const step = Math.max(1, Math.floor(n / 20000));
  // samples: (x, y, z, weight)
  const samples = [];
  if (faces && faces.length) {
    for (let f = 0; f < faces.length; f += 3) {
      const p = [faces[f], faces[f + 1], faces[f + 2]].map((i) => [positions[3 * i], positions[3 * i + 1], positions[3 * i + 2]]);
      const u = [0, 1, 2].map((c) => p[1][c] - p[0][c]), w = [0, 1, 2].map((c) => p[2][c] - p[0][c]);
      const area = Math.hypot(u[1] * w[2] - u[2] * w[1], u[2] * w[0] - u[0] * w[2], u[0] * w[1] - u[1] * w[0]);
      samples.push([0, 1, 2].map((c) => (p[0][c] + p[1][c] + p[2][c]) / 3).concat([area]));
    }
  } else {
    for (let i = 0; i < n; i += step) samples.push([positions[3 * i], positions[3 * i + 1], positions[3 * i + 2], 1]);
  }
  const mean = [0, 0, 0];
  let total = 0;
  for (const s of samples) { for (let c = 0; c < 3; c++) mean[c] += s[3] * s[c]; total += s[3]; }
  for (let c = 0; c < 3; c++) mean[c] /= total || 1;
  const a = [[0, 0, 0], [0, 0, 0], [0, 0, 0]];
  for (const s of samples) {
    const d = [0, 1, 2].map((c) => s[c] - mean[c]);
    for (let r = 0; r < 3; r++) for (let c = 0; c < 3; c++) a[r][c] += s[3] * d[r] * d[c];
  }
  const v = [[1, 0, 0], [0, 1, 0], [0, 0, 1]];
  for (let sweep = 0; sweep < 50; sweep++) {
    const off = Math.abs(a[0][1]) + Math.abs(a[0][2]) + Math.abs(a[1][2]);
    if (off < 1e-12 * (Math.abs(a[0][0]) + Math.abs(a[1][1]) + Math.abs(a[2][2]) + 1e-300)) break;
    for (const [p, q] of [[0, 1], [0, 2], [1, 2]]) {
      if (Math.abs(a[p][q]) < 1e-300) continue;
      const theta = (a[q][q] - a[p][p]) / (2 * a[p][q]);
      const t = Math.sign(theta || 1) / (Math.abs(theta) + Math.sqrt(theta * theta + 1));
      const cos = 1 / Math.sqrt(t * t + 1), sin = t * cos;
      for (let k = 0; k < 3; k++) {
        const akp = a[k][p], akq = a[k][q];
        a[k][p] = cos * akp - sin * akq; a[k][q] = sin * akp + cos * akq;
      }
      for (let k = 0; k < 3; k++) {
        const apk = a[p][k], aqk = a[q][k];
        a[p][k] = cos * apk - sin * aqk; a[q][k] = sin * apk + cos * aqk;
      }
      for (let k = 0; k < 3; k++) {
        const vkp = v[k][p], vkq = v[k][q];
        v[k][p] = cos * vkp - sin * vkq; v[k][q] = sin * vkp + cos * vkq;
      }
    }
  }
  let least = 0;
  for (let c = 1; c < 3; c++) if (a[c][c] < a[least][least]) least = c;
  const towards = new THREE.Vector3(v[0][least], v[1][least], v[2][least]).normalize();
  // the side most normals face when they lean one way; a closed shape's face both sides
  // alike: then the side of the bounding box's middle with more vertices (more detail)
  let sum = 0, spread = 0;
  if (normals) {
    for (let i = 0; i < n; i += step) {
      const along = normals[3 * i] * towards.x + normals[3 * i + 1] * towards.y + normals[3 * i + 2] * towards.z;
      sum += along; spread += Math.abs(along);
    }
  }
  if (normals && Math.abs(sum) >= 0.2 * spread) {
    if (sum < 0) towards.negate();
  } else {
    const low = [Infinity, Infinity, Infinity], high = [-Infinity, -Infinity, -Infinity];
    for (let i = 0; i < n; i++) for (let c = 0; c < 3; c++) {
      low[c] = Math.min(low[c], positions[3 * i + c]); high[c] = Math.max(high[c], positions[3 * i + c]);
    }
    let side = 0;
    for (let i = 0; i < n; i += step) {
      const d = (positions[3 * i] - (low[0] + high[0]) / 2) * towards.x
        + (positions[3 * i + 1] - (low[1] + high[1]) / 2) * towards.y
        + (positions[3 * i + 2] - (low[2] + high[2]) / 2) * towards.z;
      side += Math.sign(d);
    }
    if (side < 0) towards.negate();
  }
  const up = Math.abs(towards.y) > 0.9 ? new THREE.Vector3(0, 0, 1) : new THREE.Vector3(0, 1, 0);
  return { towards, up };
}

function disc() {
  const canvas = document.createElement('canvas');
  canvas.width = canvas.height = 64;
  const context = canvas.getContext('2d');
  context.fillStyle = '#fff';
  context.beginPath();
  context.arc(32, 32, 31, 0, 2 * Math.PI);
  context.fill();
  return new THREE.CanvasTexture(canvas);
}

/** sRGB 0–255 to linear 0–1 (three.js shades in linear light). */
export function linear(value) {
  const c = value / 255;
  return c <= 0.04045 ? c / 12.92 : ((c + 0.055) / 1.055) ** 2.4;
}

export { THREE };
