varying vec3 vNormal;
varying vec4 vVertex;
void main(void) {
    vec3 N = normalize(vNormal);
    vec3 p = vVertex.xyz;
    gl_FragColor = vec4(reflectionModel(N, lightVector(p), normalize(-p)), 1.0);
}
