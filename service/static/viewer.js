// The 3D view of a job's scene.glb: orbit controls, plane colours, camera frusta, the "upright" toggle.
//
// The GLB is metric and in glTF axes (+Y up). Its scene extras say its world (export/frame.py:
// `world_from_camera1`, the root's `gltf_from_world`) and the scene's gravity (`gravity_T_world_from_1`).
// The viewer shows it either in camera 1's frame (glTF = diag(1, -1, -1) · camera 1 OpenCV, camera 1 at
// the origin) or upright (glTF = the z-up gravity world, z -> +Y: the floor level, at y = 0 where its
// height is known), whichever frame the file was written in: one rigid matrix on a group around the
// model. It frames the scene for the eye but never scales it.
import * as THREE from 'three';
import { GLTFLoader } from 'three/addons/loaders/GLTFLoader.js';
import { OrbitControls } from 'three/addons/controls/OrbitControls.js';

const BACKGROUND = 0x1d232a;
const FRUSTUM_COLOURS = [0xffffff, 0xffc940, 0x4fd1c5, 0xf687b3, 0x90cdf4, 0xc6f68d];
const CAMERA_NODE = /(^|[_\-\s])(cam|camera|frustum)/i;
const GLTF_FROM_OPENCV = new THREE.Matrix4().makeScale(1, -1, -1);
const GLTF_FROM_ZUP = new THREE.Matrix4().set(1, 0, 0, 0, 0, 0, 1, 0, 0, -1, 0, 0, 0, 0, 0, 1);

/** A row-major 4x4 list (the GLB extras' matrices) as a THREE.Matrix4 (null when absent or malformed). */
function matrix4(rows) {
  if (!Array.isArray(rows) || rows.length !== 4 || rows.some((r) => !Array.isArray(r) || r.length !== 4)) return null;
  const flat = rows.flat();
  return flat.every(Number.isFinite) ? new THREE.Matrix4().set(...flat) : null;
}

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
    this.pivot = new THREE.Group(); // the model, under the matrix of the chosen view (camera or upright)
    this.pivot.matrixAutoUpdate = false;
    this.scene.add(this.pivot);
    this.frusta = new THREE.Group(); // camera frusta (from the GLB if it has them, else drawn here)
    this.frusta.matrixAutoUpdate = false;
    this.scene.add(this.frusta);
    this.upright = false;
    this.frameInfo = null; // the GLB's frame and gravity (`frameOf`), null when it says nothing
    canvas.sceneViewer = this; // for the page's tests (a property, not an attribute)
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
      this.pivot.remove(this.model);
      disposeTree(this.model);
    }
    this.frusta.clear();
    this.model = gltf.scene;
    this.frameInfo = frameOf(gltf.scene.userData || {});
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
    this.pivot.add(this.model);
    this.applyView();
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
    return { meshes: countMeshes(this.model), cameraNodes: cameraNodes.length, frame: this.frameInfo };
  }

  /** Whether the upright view can be shown (the GLB says its frame and the scene's gravity). */
  canShowUpright() {
    return Boolean(this.frameInfo);
  }

  /** Show the scene upright (z-up gravity world as glTF +Y) or in camera 1's frame; re-frames the eye. */
  setUpright(on) {
    this.upright = Boolean(on) && this.canShowUpright();
    this.applyView();
    if (this.model) this.frame();
    this.render();
    return this.upright;
  }

  /** The pivot's matrix: display = D · inv(world_from_camera1) · inv(gltf_from_world) · (the file's glTF),
   * D = GLTF_FROM_OPENCV (camera view) or GLTF_FROM_ZUP · T_world_from_1 (upright); the frusta drawn from
   * result.json (in camera view coordinates) get D · inv(GLTF_FROM_OPENCV). */
  applyView() {
    const info = this.frameInfo;
    if (!info) {
      this.pivot.matrix.identity();
      this.frusta.matrix.identity();
    } else {
      const D = this.upright ? GLTF_FROM_ZUP.clone().multiply(info.gravity) : GLTF_FROM_OPENCV.clone();
      const fileToCamera1 = info.gltfFromWorld.clone().multiply(info.worldFromCamera1).invert();
      this.pivot.matrix.copy(D.clone().multiply(fileToCamera1));
      this.frusta.matrix.copy(D.clone().multiply(GLTF_FROM_OPENCV.clone().invert()));
    }
    this.pivot.matrixWorldNeedsUpdate = true;
    this.frusta.matrixWorldNeedsUpdate = true;
  }

  /** World-space bounds [[minx, miny, minz], [maxx, maxy, maxz]] of the node named `name` (tests). */
  nodeBounds(name) {
    const node = this.model?.getObjectByName(name);
    if (!node) return null;
    this.scene.updateMatrixWorld(true);
    const box = new THREE.Box3().setFromObject(node, true); // precise: from the vertices, not the local box
    return [box.min.toArray(), box.max.toArray()];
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
    this.scene.updateMatrixWorld(true);
    const box = new THREE.Box3().setFromObject(this.model);
    box.union(new THREE.Box3().setFromObject(this.frusta));
    if (box.isEmpty()) box.setFromCenterAndSize(new THREE.Vector3(0, 0, -2), new THREE.Vector3(2, 2, 2));
    const sphere = box.getBoundingSphere(new THREE.Sphere());
    const radius = Math.max(sphere.radius, 0.1);
    const vfov = THREE.MathUtils.degToRad(this.camera.fov);
    const hfov = 2 * Math.atan(Math.tan(vfov / 2) * this.camera.aspect);
    const distance = (radius / Math.tan(Math.min(vfov, hfov) / 2)) * 0.8; // the sphere over-covers a room
    const direction = this.eyeDirection(); // behind camera 1 (against its view), a little right and above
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

  /** Unit direction from the scene's centre to the eye: against camera 1's viewing direction made
   * horizontal, plus 0.3 of its right and 0.35 up (+Y): (0.3, 0.35, 1) in camera 1's frame. */
  eyeDirection() {
    const m = this.frameInfo ? this.pivot.matrix.clone().multiply(this.frameInfo.gltfFromWorld).multiply(this.frameInfo.worldFromCamera1) : GLTF_FROM_OPENCV;
    const forward = new THREE.Vector3(0, 0, 1).transformDirection(m).setY(0);
    const right = new THREE.Vector3(1, 0, 0).transformDirection(m).setY(0);
    if (forward.lengthSq() < 1e-6 || right.lengthSq() < 1e-6) return new THREE.Vector3(0.3, 0.35, 1.0).normalize();
    forward.normalize();
    right.normalize();
    return forward.negate().addScaledVector(right, 0.3).add(new THREE.Vector3(0, 0.35, 0)).normalize();
  }

  resetView() {
    this.controls.reset();
    this.render();
  }

  clear() {
    if (this.model) {
      this.pivot.remove(this.model);
      disposeTree(this.model);
      this.model = null;
    }
    this.frusta.clear();
    this.framed = false;
    this.render();
  }
}

/** The GLB scene extras' frame (export/frame.py `metadata`): matrices as THREE.Matrix4, or null. */
function frameOf(extras) {
  const worldFromCamera1 = matrix4(extras.world_from_camera1);
  const gltfFromWorld = matrix4(extras.gltf_from_world);
  const gravity = matrix4(extras.gravity_T_world_from_1);
  if (!worldFromCamera1 || !gltfFromWorld || !gravity) return null;
  return {
    frame: extras.frame_option || 'camera',
    worldFromCamera1,
    gltfFromWorld,
    gravity,
    source: extras.gravity_source || 'none',
    confidence: Number(extras.gravity_confidence) || 0,
    reason: extras.gravity_reason || '',
    floorKnown: extras.floor_height_m !== null && extras.floor_height_m !== undefined,
  };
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
