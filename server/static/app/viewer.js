// One WebGL view of a shape: three.js with its GLTFLoader (no Draco/KTX2/meshopt decoders are attached, so
// nothing is ever fetched from elsewhere), orbit controls, and an optional translucent region box.
// Shapes arrive in wavediff's normalised frame [-1, 1]³ (y up), the frame regions are given in.
// It renders on demand, not every frame, so an idle page costs no CPU.
import * as THREE from 'three';
import { GLTFLoader } from 'three/addons/loaders/GLTFLoader.js';
import { OrbitControls } from 'three/addons/controls/OrbitControls.js';

const BACKGROUND = 0xe9e6df;
const CLAY = new THREE.MeshStandardMaterial({ color: 0xc8b08a, roughness: 0.75, metalness: 0.0, side: THREE.DoubleSide });

export class ShapeViewer {
  constructor(element) {
    this.element = element;
    this.renderer = new THREE.WebGLRenderer({ antialias: true });
    this.renderer.setPixelRatio(Math.min(window.devicePixelRatio || 1, 2));
    this.renderer.setClearColor(BACKGROUND);
    element.appendChild(this.renderer.domElement);

    this.scene = new THREE.Scene();
    this.scene.add(new THREE.HemisphereLight(0xffffff, 0x8a8070, 1.6));
    const sun = new THREE.DirectionalLight(0xffffff, 2.0);
    sun.position.set(2, 3, 2.5);
    this.scene.add(sun);
    const frame = new THREE.LineSegments(new THREE.EdgesGeometry(new THREE.BoxGeometry(2, 2, 2)),
      new THREE.LineBasicMaterial({ color: 0x9ca3af, transparent: true, opacity: 0.35 }));
    this.scene.add(frame);

    this.camera = new THREE.PerspectiveCamera(35, 1, 0.05, 50);
    this.camera.position.set(3.2, 2.1, 4.2); // the whole [-1, 1]³ frame in view
    this.controls = new OrbitControls(this.camera, this.renderer.domElement);
    this.controls.addEventListener('change', () => this.render());

    this.shape = null;
    this.box = null;
    this.loader = new GLTFLoader();
    new ResizeObserver(() => this.resize()).observe(element);
    this.resize();
  }

  resize() {
    const { clientWidth: w, clientHeight: h } = this.element;
    if (!w || !h) return;
    this.renderer.setSize(w, h, false);
    this.camera.aspect = w / h;
    this.camera.updateProjectionMatrix();
    this.render();
  }

  render() { this.renderer.render(this.scene, this.camera); }

  // Show a GLB (an ArrayBuffer); resolves once it is drawn, and fires 'shape-load' on the element.
  async show(glb, label = '') {
    const gltf = await this.loader.parseAsync(glb, '');
    if (this.shape) {
      this.scene.remove(this.shape);
      this.shape.traverse((o) => o.geometry?.dispose());
    }
    let faces = 0;
    gltf.scene.traverse((o) => {
      if (!o.isMesh) return;
      if (!o.geometry.attributes.normal) o.geometry.computeVertexNormals();
      o.material = CLAY;
      faces += (o.geometry.index ? o.geometry.index.count : o.geometry.attributes.position.count) / 3;
    });
    this.shape = gltf.scene;
    this.scene.add(this.shape);
    this.element.querySelector('.placeholder')?.remove();
    this.render();
    this.element.dataset.state = 'loaded';
    this.element.dataset.shape = label;
    this.element.dispatchEvent(new CustomEvent('shape-load', { detail: { label, faces } }));
  }

  // The region as a translucent box (null hides it).
  setBox(region) {
    if (this.box) { this.scene.remove(this.box); this.box = null; }
    if (region) {
      const size = [0, 1, 2].map((i) => region.max[i] - region.min[i]);
      const centre = [0, 1, 2].map((i) => (region.max[i] + region.min[i]) / 2);
      const geometry = new THREE.BoxGeometry(...size);
      this.box = new THREE.Group();
      this.box.add(new THREE.Mesh(geometry, new THREE.MeshBasicMaterial(
        { color: 0x2563eb, transparent: true, opacity: 0.22, depthWrite: false })));
      this.box.add(new THREE.LineSegments(new THREE.EdgesGeometry(geometry),
        new THREE.LineBasicMaterial({ color: 0x1d4ed8 })));
      this.box.position.set(...centre);
      this.scene.add(this.box);
    }
    this.render();
  }
}
