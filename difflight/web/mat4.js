// difflight: the few matrix functions the page needs, with glMatrix's semantics (column-major
// Float64Array(16), column vectors), written for this page so that it fetches nothing from the
// network. They mirror difflight/camera.py; the still mesh is drawn with the float32 matrices
// Python computed (/scene.json), these serve the turning mesh.

export function identity() {
  const m = new Float64Array(16);
  m[0] = m[5] = m[10] = m[15] = 1;
  return m;
}

// a * b (column-major)
export function multiply(a, b) {
  const out = new Float64Array(16);
  for (let c = 0; c < 4; c++) {
    for (let r = 0; r < 4; r++) {
      let s = 0;
      for (let k = 0; k < 4; k++) s += a[k * 4 + r] * b[c * 4 + k];
      out[c * 4 + r] = s;
    }
  }
  return out;
}

// glMatrix mat4.perspective(fovy, aspect, near, far), fovy in radians
export function perspective(fovy, aspect, near, far) {
  const f = 1 / Math.tan(fovy / 2), nf = 1 / (near - far);
  const m = new Float64Array(16);
  m[0] = f / aspect;
  m[5] = f;
  m[10] = (far + near) * nf;
  m[11] = -1;
  m[14] = 2 * far * near * nf;
  return m;
}

function sub(a, b) { return [a[0] - b[0], a[1] - b[1], a[2] - b[2]]; }
function cross(a, b) { return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]; }
function unit(a) { const n = Math.hypot(a[0], a[1], a[2]); return [a[0] / n, a[1] / n, a[2] / n]; }

// glMatrix mat4.lookAt(eye, center, up): world -> eye
export function lookAt(eye, center, up) {
  const z = unit(sub(eye, center));
  const x = unit(cross(up, z));
  const y = cross(z, x);
  const m = identity();
  for (let i = 0; i < 3; i++) {
    m[i * 4 + 0] = x[i];
    m[i * 4 + 1] = y[i];
    m[i * 4 + 2] = z[i];
  }
  m[12] = -(x[0] * eye[0] + x[1] * eye[1] + x[2] * eye[2]);
  m[13] = -(y[0] * eye[0] + y[1] * eye[1] + y[2] * eye[2]);
  m[14] = -(z[0] * eye[0] + z[1] * eye[1] + z[2] * eye[2]);
  return m;
}

// right-handed rotation about x (0), y (1) or z (2), in degrees
export function rotation(axis, degrees) {
  const t = degrees * Math.PI / 180, c = Math.cos(t), s = Math.sin(t);
  const [i, j] = [[1, 2], [2, 0], [0, 1]][axis];
  const m = identity();
  m[i * 4 + i] = c; m[j * 4 + i] = -s;  // row i, column j = -s
  m[i * 4 + j] = s; m[j * 4 + j] = c;   // row j, column i = s
  return m;
}

export function translation(t) {
  const m = identity();
  m[12] = t[0]; m[13] = t[1]; m[14] = t[2];
  return m;
}

export function scaling(s) {
  const m = identity();
  m[0] = m[5] = m[10] = s;
  return m;
}

// M = T Rz Ry Rx S, as difflight.camera.model_matrix
export function modelMatrix(translate, rotateDeg, scale) {
  let m = translation(translate);
  m = multiply(m, rotation(2, rotateDeg[2]));
  m = multiply(m, rotation(1, rotateDeg[1]));
  m = multiply(m, rotation(0, rotateDeg[0]));
  return multiply(m, scaling(scale));
}

// glMatrix mat3.normalFromMat4: the inverse transpose of the upper-left 3x3, column-major Float64Array(9)
export function normalFromMat4(a) {
  const a00 = a[0], a01 = a[1], a02 = a[2];
  const a10 = a[4], a11 = a[5], a12 = a[6];
  const a20 = a[8], a21 = a[9], a22 = a[10];
  const b01 = a22 * a11 - a12 * a21, b11 = -a22 * a10 + a12 * a20, b21 = a21 * a10 - a11 * a20;
  const det = a00 * b01 + a01 * b11 + a02 * b21;
  const inv = 1 / det;
  const out = new Float64Array(9);
  // out = transpose(inverse(A)), A the 3x3 with columns (a00 a01 a02), (a10 a11 a12), (a20 a21 a22)
  out[0] = b01 * inv;
  out[1] = b11 * inv;
  out[2] = b21 * inv;
  out[3] = (-a22 * a01 + a02 * a21) * inv;
  out[4] = (a22 * a00 - a02 * a20) * inv;
  out[5] = (-a21 * a00 + a01 * a20) * inv;
  out[6] = (a12 * a01 - a02 * a11) * inv;
  out[7] = (-a12 * a00 + a02 * a10) * inv;
  out[8] = (a11 * a00 - a01 * a10) * inv;
  return out;
}
