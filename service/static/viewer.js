// The 3D view of a job's scene.glb: orbit controls, plane colours, camera frusta.
//
// The GLB is metric and in glTF axes (+Y up, -Z forward; camera 1 at the origin), converted from the
// OpenCV frame of the result JSON by diag(1, -1, -1). The viewer frames the scene for the eye but never
// moves or scales its vertices.
import * as THREE from 'three';
import { GLTFLoader } from 'three/addons/loaders/GLTFLoader.js';
import { OrbitControls } from 'three/addons/controls/OrbitControls.js';

const BACKGROUND = 0x1d232a;
const FRUSTUM_COLOURS = [0xffffff, 0xffc940, 0x4fd1c5, 0xf687b3, 0x90cdf4, 0xc6f68d];
const CAMERA_NODE = /(^|[_\-\s])(cam|camera|frustum)/i;

export class SceneViewer {
  constructor(canvas) {
    this.canvas = canvas;
    this.renderer = new THREE.WebGLRenderer({ canvas, antialias: true, preserveDrawingBuffer: true });
    this.renderer.setPixelRatio(Math.min(window.devicePixelRatio || 1, 2));
    this.scene = new THREE.Scene();
    this.scene.background = new THREE.Color(BACKGROUND);
    this.camera = new THREE.PerspectiveCamera(60, 1, 0.01, 1000);
    this.controls = new OrbitControls(this.camera, canvas);
    this.controls.addEventListener('change', () => this.render());
    this.scene.add(new THREE.HemisphereLight(0xffffff, 0x445566, 2.2));
    const sun = new THREE.DirectionalLight(0xffffff, 1.2);
    sun.position.set(1, 2, 1.5);
    this.scene.add(sun);
    this.model = null; // the loaded glTF scene
    this.frusta = new THREE.Group(); // camera frusta (from the GLB if it has them, else drawn here)
    this.scene.add(this.frusta);
    this.framed = false;
    new ResizeObserver(() => this.resize()).observe(canvas);
    this.resize();
  }

  resize() {
    const w = this.canvas.clientWidth || 640;
    const h = this.canvas.clientHeight || 400;
    this.renderer.setSize(w, h, false);
    this.camera.aspect = w / h;
    this.camera.updateProjectionMatrix();
    this.render();
  }

  render() {
    this.renderer.render(this.scene, this.camera);
  }

  /** Show a GLB (an ArrayBuffer). `views` are the result JSON's views (for frusta when the GLB has none). */
  async show(glbBytes, views) {
    const gltf = await new GLTFLoader().parseAsync(glbBytes, '');
    if (this.model) {
      this.scene.remove(this.model);
      disposeTree(this.model);
    }
    this.frusta.clear();
    this.model = gltf.scene;
    const cameraNodes = [];
    this.model.traverse((node) => {
      if (node !== this.model && CAMERA_NODE.test(node.name || '')) cameraNodes.push(node);
      if (node.isMesh) {
        // planes are thin: draw both faces. glTF's default material is fully metallic, which renders
        // nearly black without an environment map: keep the plane colours readable instead.
        for (const m of [node.material].flat()) {
          m.side = THREE.DoubleSide;
          if ('metalness' in m) m.metalness = Math.min(m.metalness, 0.1);
        }
      }
    });
    this.scene.add(this.model);
    if (cameraNodes.length) {
      this.cameraNodes = cameraNodes;
    } else {
      this.cameraNodes = [];
      this.drawFrusta(views || []);
    }
    if (!this.framed) {
      this.frame();
      this.framed = true;
    }
    this.render();
    return { meshes: countMeshes(this.model), cameraNodes: cameraNodes.length };
  }

  setCamerasVisible(visible) {
    this.frusta.visible = visible;
    for (const n of this.cameraNodes || []) n.visible = visible;
    this.render();
  }

  /** Frusta from the result JSON: T_1_from_k (OpenCV) and K, turned into glTF axes. */
  drawFrusta(views) {
    const cv2gl = new THREE.Matrix4().makeScale(1, -1, -1);
    views.forEach((view, i) => {
      const T = view.T_1_from_k;
      const K = view.K || view.intrinsics?.K;
      const w = view.width;
      const h = view.height;
      if (!T || !K || !w || !h) return;
      const pose = new THREE.Matrix4().set(...T.flat());
      const toGl = cv2gl.clone().multiply(pose); // camera-k (OpenCV) -> glTF world
      const depth = 0.3; // metres: a readable frustum size for rooms
      const [fx, fy, cx, cy] = [K[0][0], K[1][1], K[0][2], K[1][2]];
      const corners = [
        [0, 0],
        [w, 0],
        [w, h],
        [0, h],
      ].map(([u, v]) => new THREE.Vector3(((u - cx) / fx) * depth, ((v - cy) / fy) * depth, depth));
      const apex = new THREE.Vector3(0, 0, 0);
      const pts = [];
      for (let c = 0; c < 4; c++) {
        pts.push(apex, corners[c], corners[c], corners[(c + 1) % 4]);
      }
      const geometry = new THREE.BufferGeometry().setFromPoints(pts.map((p) => p.clone().applyMatrix4(toGl)));
      const colour = FRUSTUM_COLOURS[i % FRUSTUM_COLOURS.length];
      const lines = new THREE.LineSegments(geometry, new THREE.LineBasicMaterial({ color: colour }));
      lines.name = `frustum_view_${i + 1}`;
      this.frusta.add(lines);
    });
  }

  /** Put the eye a little behind and above camera 1, far enough back that the whole scene fits the view. */
  frame() {
    const box = new THREE.Box3().setFromObject(this.model);
    box.union(new THREE.Box3().setFromObject(this.frusta));
    if (box.isEmpty()) box.setFromCenterAndSize(new THREE.Vector3(0, 0, -2), new THREE.Vector3(2, 2, 2));
    const sphere = box.getBoundingSphere(new THREE.Sphere());
    const radius = Math.max(sphere.radius, 0.1);
    const vfov = THREE.MathUtils.degToRad(this.camera.fov);
    const hfov = 2 * Math.atan(Math.tan(vfov / 2) * this.camera.aspect);
    const distance = (radius / Math.tan(Math.min(vfov, hfov) / 2)) * 0.8; // the sphere over-covers a room
    const direction = new THREE.Vector3(0.3, 0.35, 1.0).normalize(); // behind (+Z) and above (+Y) camera 1
    this.camera.position.copy(sphere.center).addScaledVector(direction, distance);
    this.camera.near = Math.max(distance / 1000, 0.001);
    this.camera.far = distance + radius * 4;
    this.camera.updateProjectionMatrix();
    this.controls.target.copy(sphere.center);
    this.controls.update();
    this.controls.saveState();
  }

  /** The nearest plane mesh under a client point: {x, y, z} (world, glTF axes) and its plane id, or null. */
  pick(clientX, clientY) {
    if (!this.model) return null;
    const rect = this.canvas.getBoundingClientRect();
    const ndc = new THREE.Vector2(((clientX - rect.left) / rect.width) * 2 - 1, -((clientY - rect.top) / rect.height) * 2 + 1);
    const ray = new THREE.Raycaster();
    ray.setFromCamera(ndc, this.camera);
    const meshes = [];
    this.model.traverse((o) => {
      if (o.isMesh && !CAMERA_NODE.test(o.name || '') && !CAMERA_NODE.test(o.parent?.name || '')) meshes.push(o);
    });
    const hit = ray.intersectObjects(meshes, false)[0];
    if (!hit) return null;
    let node = hit.object;
    let id = null;
    while (node && id === null) {
      const match = /plane_(\d+)/.exec(node.name || '');
      if (match) id = Number(match[1]);
      node = node.parent;
    }
    return { x: hit.point.x, y: hit.point.y, z: hit.point.z, plane: id };
  }

  /** Draw the measure tool's points (world, glTF axes) and the line between two. */
  markPoints(points) {
    if (this.marks) {
      this.scene.remove(this.marks);
      disposeTree(this.marks);
    }
    this.marks = new THREE.Group();
    const size = 0.03;
    for (const p of points) {
      const dot = new THREE.Mesh(new THREE.SphereGeometry(size, 12, 8), new THREE.MeshBasicMaterial({ color: 0xffd400 }));
      dot.position.set(p.x, p.y, p.z);
      this.marks.add(dot);
    }
    if (points.length === 2) {
      const g = new THREE.BufferGeometry().setFromPoints(points.map((p) => new THREE.Vector3(p.x, p.y, p.z)));
      this.marks.add(new THREE.Line(g, new THREE.LineBasicMaterial({ color: 0xffd400 })));
    }
    this.scene.add(this.marks);
    this.render();
  }

  resetView() {
    this.controls.reset();
    this.render();
  }

  clear() {
    if (this.model) {
      this.scene.remove(this.model);
      disposeTree(this.model);
      this.model = null;
    }
    this.frusta.clear();
    this.framed = false;
    this.render();
  }
}

function countMeshes(root) {
  let n = 0;
  root.traverse((o) => {
    if (o.isMesh) n += 1;
  });
  return n;
}

function disposeTree(root) {
  root.traverse((o) => {
    o.geometry?.dispose();
    for (const m of [o.material].flat().filter(Boolean)) {
      m.map?.dispose();
      m.dispose();
    }
  });
}
