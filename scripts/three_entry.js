// The three.js names the viewer page imports (service/vgiga_service/viewer_assets/viewer.js).
// scripts/refresh_three.sh bundles exactly these into one minified ES module; a name the
// page needs must be added here and the script rerun.
export {
  AmbientLight, BoxGeometry, BufferAttribute, BufferGeometry, Color, CylinderGeometry,
  DirectionalLight, DoubleSide, EdgesGeometry, Group, HemisphereLight, Line, LineBasicMaterial,
  LineSegments, Matrix4, Mesh, MeshBasicMaterial, MeshLambertMaterial, MeshStandardMaterial,
  PerspectiveCamera, PlaneGeometry, Quaternion, Raycaster, Scene, SphereGeometry, Vector2,
  Vector3, WebGLRenderer,
} from "three";
export { OrbitControls } from "three/addons/controls/OrbitControls.js";
export { MarchingCubes } from "three/addons/objects/MarchingCubes.js";
