// difflight: the lecture's five reflection models, one source of truth for the GL reference
// (Mesa llvmpipe / NVIDIA through moderngl) and the browser page (WebGL 1). GLSL ES 1.00.
// Mirrors difflight/reflect.py operation for operation. Every constant of the lecture's
// shaders is a uniform whose default (set by the host) is the lecture's value.
//
// L is the direction in which the light travels (docs/conventions.md, departure 1), N the unit normal,
// V the unit vector to the eye, all in eye space. The host selects a model by defining one of
// MODEL_LAMBERT, MODEL_PHONG, MODEL_BLINN, MODEL_TOON, MODEL_MINNAERT, and the light by
// LIGHT_POINT or LIGHT_DIRECTIONAL.

uniform vec3 uColor;                 // material colour C
uniform vec3 uAmbient;               // ambient colour A (lecture: 0.1 for Phong/Blinn, 0 otherwise)
uniform float uShininess;            // s (lecture: 30.0; 20.0 in 11.4)
uniform float uK;                    // Minnaert k (lecture: 0.7)
uniform vec3 uToonThresholds;        // lecture: 0.95, 0.5, 0.2
uniform vec4 uToonLevels;            // lecture: 1.0, 0.7, 0.2, 0.05
uniform vec3 uSpecular;              // the highlight's colour S (lecture: uColor)
uniform float uLightIntensity;       // I, scales the diffuse and specular terms (lecture: 1.0)
uniform mat4 uLightMatrix;           // world -> eye (the view matrix)
uniform vec3 uLightDirection;        // directional light, world space, the way the light travels
uniform vec3 uPointLightLocation;    // point light, world space

// GLSL's pow is undefined for a base <= 0; here it is 0 there (as difflight.reflect.safe_pow).
float safePow(float x, float y) {
    return x > 0.0 ? pow(x, y) : 0.0;
}

vec3 lightVector(vec3 p) {
#ifdef LIGHT_POINT
    vec4 lightLocation = uLightMatrix * vec4(uPointLightLocation, 1.0);
    return normalize(p - lightLocation.xyz);
#else
    return normalize(mat3(uLightMatrix) * uLightDirection);
#endif
}

vec3 reflectionModel(vec3 N, vec3 L, vec3 V) {
    float lambertComponent = max(dot(N, -L), 0.0);
#if defined(MODEL_LAMBERT)
    return uAmbient + uColor * (lambertComponent * uLightIntensity);
#elif defined(MODEL_PHONG)
    vec3 E = reflect(L, N);
    float specular = safePow(max(dot(E, V), 0.0), uShininess);
    return uAmbient + uColor * (lambertComponent * uLightIntensity) + uSpecular * (specular * uLightIntensity);
#elif defined(MODEL_BLINN)
    vec3 halfwayVector = normalize(-L + V);
    float specular = safePow(max(dot(halfwayVector, N), 0.0), uShininess);
    return uAmbient + uColor * (lambertComponent * uLightIntensity) + uSpecular * (specular * uLightIntensity);
#elif defined(MODEL_TOON)
    float level;
    if (lambertComponent > uToonThresholds.x) {
        level = uToonLevels.x;
    } else if (lambertComponent > uToonThresholds.y) {
        level = uToonLevels.y;
    } else if (lambertComponent > uToonThresholds.z) {
        level = uToonLevels.z;
    } else {
        level = uToonLevels.w;
    }
    return uAmbient + uColor * (level * uLightIntensity);
#elif defined(MODEL_MINNAERT)
    float p1 = safePow(lambertComponent, 1.0 + uK);
    float p2 = safePow(max(1.0 - dot(N, V), 0.0), 1.0 - uK);
    return uAmbient + uColor * (p1 * uLightIntensity) * p2;
#endif
}
