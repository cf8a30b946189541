// Mesh files in the formats the UI offers, made in the browser from a shape's GLB with three.js's exporters
// (workers store GLB alone by default; the server is not asked to convert). The same vertices and triangles
// in the same frame as the GLB; PLY and STL are binary.
import { GLTFLoader } from 'three/addons/loaders/GLTFLoader.js';
import { OBJExporter } from 'three/addons/exporters/OBJExporter.js';
import { PLYExporter } from 'three/addons/exporters/PLYExporter.js';
import { STLExporter } from 'three/addons/exporters/STLExporter.js';

export const MIME_TYPES = {
  glb: 'model/gltf-binary', obj: 'model/obj', ply: 'application/octet-stream', stl: 'model/stl',
};

// `glb` (an ArrayBuffer) as `format`: an ArrayBuffer, DataView or string, ready for a Blob.
export async function convertGlb(glb, format) {
  if (format === 'glb') return glb;
  const { scene } = await new GLTFLoader().parseAsync(glb, '');
  scene.updateMatrixWorld(true); // the exporters write world coordinates, as trimesh reads the GLB
  switch (format) {
    case 'obj': return new OBJExporter().parse(scene);
    case 'ply': return new PLYExporter().parse(scene, null, { binary: true, littleEndian: true });
    case 'stl': return new STLExporter().parse(scene, { binary: true });
    default: throw new Error(`the UI cannot make ${format} files`);
  }
}
