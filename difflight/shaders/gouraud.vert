// Gouraud interpolation: the reflection model runs per vertex; the colour is the varying.
attribute vec3 aVertexPosition;
attribute vec3 aVertexNormal;
uniform mat4 uMVMatrix;
uniform mat4 uPMatrix;
uniform mat3 uNMatrix;
varying vec4 vFinalColor;
void main(void) {
    vec4 vertex = uMVMatrix * vec4(aVertexPosition, 1.0);
    vec3 N = normalize(uNMatrix * aVertexNormal);
    vec3 p = vertex.xyz;
    vFinalColor = vec4(reflectionModel(N, lightVector(p), normalize(-p)), 1.0);
    gl_Position = uPMatrix * vertex;
}
