// Phong interpolation (and flat, whose vertices carry their face's normal): the normal and
// the eye-space position are the varyings.
attribute vec3 aVertexPosition;
attribute vec3 aVertexNormal;
uniform mat4 uMVMatrix;
uniform mat4 uPMatrix;
uniform mat3 uNMatrix;
varying vec3 vNormal;
varying vec4 vVertex;
void main(void) {
    vNormal = normalize(uNMatrix * aVertexNormal);
    vVertex = uMVMatrix * vec4(aVertexPosition, 1.0);
    gl_Position = uPMatrix * vVertex;
}
