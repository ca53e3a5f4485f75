/*
 * test_shade.c -- the shading model against closed-form answers.
 *
 * Optics (reflection, refraction, the critical angle, Schlick) are checked
 * directly; lighting (Lambert, Blinn-Phong, inverse square, shadows,
 * ambient, total internal reflection) through real scenes, loaded from JSON
 * and traced with Embree exactly as a render does.
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "render/optics.h"
#include "render/render.h"
#include "tests/test.h"

static const double PI = 3.14159265358979323846;

static rt_scene *load(const char *json)
{
    rt_scene *s = NULL;
    rt_error err;
    if (rt_scene_load(json, strlen(json), "test", NULL, NULL, NULL, &s, NULL,
                      &err) < 0) {
        fprintf(stderr, "scene failed to load: %s\n", err.msg);
        return NULL;
    }
    return s;
}

static void trace_at(rt_scene *s, float ox, float oy, float oz, float dx,
                     float dy, float dz, int depth, float rgb[3])
{
    float o[3] = {ox, oy, oz};
    float l = sqrtf(dx * dx + dy * dy + dz * dz);
    float d[3] = {dx / l, dy / l, dz / l};
    rt_trace(s, o, d, depth, rgb, NULL);
}

TEST(reflection_direction)
{
    vec3 d = v3_norm(v3(1, -1, 0)), n = v3(0, 1, 0);
    vec3 r = optics_reflect(d, n);
    CHECK_NEAR(r.x, 1 / sqrt(2), 1e-6);
    CHECK_NEAR(r.y, 1 / sqrt(2), 1e-6);
    CHECK_NEAR(r.z, 0, 1e-6);
    /* normal incidence comes straight back */
    r = optics_reflect(v3(0, 0, -1), v3(0, 0, 1));
    CHECK_NEAR(r.z, 1, 1e-6);
}

TEST(refraction_direction)
{
    /* 45 degrees from air into glass of 1.5: sin t = sin 45 / 1.5 */
    double ti = 45 * PI / 180;
    vec3 d = v3((float)sin(ti), 0, (float)-cos(ti)), n = v3(0, 0, 1), t;
    CHECK(optics_refract(d, n, 1.0f / 1.5f, &t));
    double st = sin(ti) / 1.5;
    CHECK_NEAR(t.x, st, 1e-6);
    CHECK_NEAR(t.z, -sqrt(1 - st * st), 1e-6);
    CHECK_NEAR(v3_len(t), 1, 1e-6);
    /* normal incidence goes straight through */
    CHECK(optics_refract(v3(0, 0, -1), n, 1.0f / 1.5f, &t));
    CHECK_NEAR(t.z, -1, 1e-6);
}

/* Critical angle asin(1/ior): just below it refracts, just above it does
 * not (leaving glass for air). */
static void critical(double ior)
{
    double crit = asin(1.0 / ior);
    vec3 n = v3(0, 0, 1), t;
    for (int k = -1; k <= 1; k += 2) {
        double a = crit + k * 0.2 * PI / 180;
        vec3 d = v3((float)sin(a), 0, (float)-cos(a));
        int refracts = optics_refract(d, n, (float)ior, &t);
        CHECK(refracts == (k < 0));
        if (refracts)   /* near the critical angle it leaves almost grazing */
            CHECK(fabs(t.z) < 0.2);
    }
}

TEST(tir_threshold)
{
    critical(1.5);      /* 41.81 degrees */
    critical(2.0);      /* 30 degrees */
    CHECK_NEAR(asin(1 / 2.0) * 180 / PI, 30.0, 1e-9);
}

TEST(schlick_limits)
{
    CHECK_NEAR(optics_schlick(1.5f, 1.0f), 0.04, 1e-6);     /* ((1-1.5)/2.5)^2 */
    CHECK_NEAR(optics_schlick(2.0f, 1.0f), 1.0 / 9.0, 1e-6);
    CHECK_NEAR(optics_schlick(1.5f, 0.0f), 1.0, 1e-6);      /* grazing */
    /* monotonic towards grazing */
    CHECK(optics_schlick(2.0f, 0.2f) > optics_schlick(2.0f, 0.8f));
}

#define PLANE_SCENE \
    "{\"camera\": {\"position\": [0, 0, 5], \"look_at\": [0, 0, 0], \"up\": [0, 1, 0]}," \
    " \"render\": {\"ambient\": [0.1, 0.1, 0.1]}," \
    " \"lights\": [{\"position\": [%g, %g, %g], \"color\": [1, 1, 1], \"energy\": %g}]," \
    " \"objects\": [{\"type\": \"plane\", \"size\": [100, 100]," \
    "   \"material\": {\"diffuse_color\": [0.25, 0.25, 0.25]," \
    "                  \"specular_color\": [%g, %g, %g], \"specular_hardness\": 50}}%s]}"

static rt_scene *plane(double lx, double ly, double lz, double energy,
                       double ks, const char *extra)
{
    char buf[2048];
    snprintf(buf, sizeof buf, PLANE_SCENE, lx, ly, lz, energy, ks, ks, ks, extra);
    return load(buf);
}

TEST(blinn_phong_peak)
{
    /* eye at (-1,0,1), light at (1,0,1): at the origin H == N exactly */
    rt_scene *s = plane(1, 0, 1, 10, 0.5, "");
    CHECK(s);
    if (!s)
        return;
    float c[3], off[3];
    trace_at(s, -1, 0, 1, 1, 0, -1, 0, c);
    double i = 10.0 / 2.0;          /* energy / d^2, d^2 = 2 */
    double expect = 0.25 * i * (1 / sqrt(2)) + 0.5 * i;
    CHECK_NEAR(c[0], expect, 1e-4);
    CHECK_NEAR(c[1], expect, 1e-4);
    /* a little off the peak the highlight falls off steeply */
    trace_at(s, -1, 0, 1, 1.5f, 0, -1, 0, off);
    CHECK(off[0] < c[0] - 0.5);
    rt_scene_free(s);
}

TEST(inverse_square_falloff)
{
    rt_scene *a = plane(0, 0, 1, 8, 0, ""), *b = plane(0, 0, 2, 8, 0, "");
    CHECK(a && b);
    if (a && b) {
        float ca[3], cb[3];
        trace_at(a, 0.5f, 0, 3, -0.5f, 0, -3, 0, ca);
        trace_at(b, 0.5f, 0, 3, -0.5f, 0, -3, 0, cb);
        CHECK_NEAR(ca[0], 0.25 * 8 / 1.0, 1e-4);
        CHECK_NEAR(cb[0], 0.25 * 8 / 4.0, 1e-4);
        CHECK_NEAR(ca[0] / cb[0], 4.0, 1e-4);
    }
    rt_scene_free(a);
    rt_scene_free(b);
}

TEST(shadowed_point_gets_only_ambient)
{
    rt_scene *s = plane(0, 0, 4, 50, 0,
        ", {\"type\": \"sphere\", \"center\": [0, 0, 2], \"radius\": 0.5}");
    CHECK(s);
    if (!s)
        return;
    float c[3];
    trace_at(s, -1, 0, 1, 1, 0, -1, 0, c);          /* hits the origin */
    CHECK_NEAR(c[0], 0.25 * 0.1, 1e-6);              /* kd * ambient */
    /* an unshadowed point gets the light and no ambient */
    trace_at(s, 2, 0, 1, 1, 0, -1, 0, c);           /* hits (3, 0, 0) */
    double d2 = 9 + 16, ndotl = 4 / sqrt(d2);
    CHECK_NEAR(c[0], 0.25 * 50 / d2 * ndotl, 1e-5);
    rt_scene_free(s);
}

TEST(diffuse_sphere_centre_pixel)
{
    /* the camera and the light at z = 5, a sphere of radius 1 at the
     * origin: the centre pixel sees (0,0,1), lit head on from d = 4 */
    const char *j =
        "{\"render\": {\"width\": 3, \"height\": 3, \"spp\": 1, \"depth\": 2},"
        " \"camera\": {\"position\": [0, 0, 5], \"look_at\": [0, 0, 0], \"up\": [0, 1, 0], \"fov\": 30},"
        " \"lights\": [{\"position\": [0, 0, 5], \"color\": [1, 0.5, 0.25], \"energy\": 100}],"
        " \"objects\": [{\"type\": \"sphere\", \"radius\": 1,"
        "   \"material\": {\"diffuse_color\": [0.5, 0.5, 0.5], \"specular_color\": [0, 0, 0]}}]}";
    rt_scene *s = load(j);
    CHECK(s);
    if (!s)
        return;
    float px[9 * 4];
    rt_stats st = {0};
    rt_render_tile(s, 0, 0, 3, 3, px, &st, NULL);
    const float *c = px + 4 * 4;
    CHECK_NEAR(c[0], 0.5 * 1.00 * 100 / 16, 1e-4);
    CHECK_NEAR(c[1], 0.5 * 0.50 * 100 / 16, 1e-4);
    CHECK_NEAR(c[2], 0.5 * 0.25 * 100 / 16, 1e-4);
    CHECK_NEAR(c[3], 1.0, 0);
    CHECK(st.camera == 9);
    rt_scene_free(s);
}

/*
 * Total internal reflection against refraction, with a different colour in
 * every direction that matters, so that mixing the two up shows.
 *
 * A glass sheet (the plane z = 0, normal +Z, ior 1.5, transmission 0.5,
 * black, no mirror) is hit at the origin from below, from inside the glass:
 * n1 = 1.5, n2 = 1. No lights, ambient 0.5, so every surface a ray reaches
 * shows its diffuse colour times 0.5 and the sheet itself adds nothing:
 *   - below, a red floor at z = -10 (the side a reflection goes to);
 *   - above, a blue background, and a small green sphere (radius 0.5) at
 *     distance 10 along the direction Snell's law gives at 20 degrees.
 * Snell: sin t = n1 / n2 * sin i. The critical angle is asin(1 / 1.5) =
 * 41.81 degrees.
 *   - At 60 degrees, 1.5 * sin 60 = 1.30 > 1: total internal reflection.
 *     The transmitted share 0.5 goes into the mirror direction, down to the
 *     floor: 0.5 * 0.5 * red = (0.25, 0, 0). Refracted instead, it would
 *     go up (blue or nothing); lost, it would be black.
 *   - At 20 degrees, sin t = 1.5 * sin 20 = 0.513, t = 30.87 degrees: the
 *     ray leaves upwards into the green sphere: 0.5 * 0.5 * green =
 *     (0, 0.25, 0). Reflected instead, it would reach the red floor; not
 *     bent (t = 20) or bent the wrong way (sin t = sin 20 / 1.5, t = 13.2),
 *     it would miss the sphere (its centre by 1.9 or 3.0 units) and see blue.
 */
TEST(total_internal_reflection_and_refraction)
{
    const double ior = 1.5, crit = asin(1 / ior);
    const double tir = 60 * PI / 180, below = 20 * PI / 180;
    const double t = asin(ior * sin(below));        /* 30.87 degrees */
    char j[2048];
    float c[3];
    rt_scene *s;

    CHECK(tir > crit && below < crit);
    CHECK_NEAR(t * 180 / PI, 30.866, 1e-3);
    snprintf(j, sizeof j,
        "{\"camera\": {\"position\": [0, 0, 5], \"look_at\": [0, 0, 0], \"up\": [0, 1, 0]},"
        " \"render\": {\"background\": [0, 0, 1], \"ambient\": [0.5, 0.5, 0.5]},"
        " \"objects\": [{\"type\": \"plane\", \"size\": [100, 100],"
        "   \"material\": {\"diffuse_color\": [0, 0, 0], \"specular_color\": [0, 0, 0],"
        "                  \"transmission\": 0.5, \"ior\": %g}},"
        "  {\"type\": \"plane\", \"size\": [200, 200], \"transform\": {\"translate\": [0, 0, -10]},"
        "   \"material\": {\"diffuse_color\": [1, 0, 0], \"specular_color\": [0, 0, 0]}},"
        "  {\"type\": \"sphere\", \"center\": [%.9g, 0, %.9g], \"radius\": 0.5,"
        "   \"material\": {\"diffuse_color\": [0, 1, 0], \"specular_color\": [0, 0, 0]}}]}",
        ior, 10 * sin(t), 10 * cos(t));
    s = load(j);
    CHECK(s);
    if (!s)
        return;
    /* beyond the critical angle: reflected, onto the red floor */
    trace_at(s, (float)-sin(tir), 0, (float)-cos(tir), (float)sin(tir), 0,
             (float)cos(tir), 1, c);
    CHECK_NEAR(c[0], 0.25, 1e-6);
    CHECK_NEAR(c[1], 0.0, 1e-6);
    CHECK_NEAR(c[2], 0.0, 1e-6);
    /* below it: refracted, bent away from the normal, into the sphere */
    trace_at(s, (float)-sin(below), 0, (float)-cos(below), (float)sin(below),
             0, (float)cos(below), 1, c);
    CHECK_NEAR(c[0], 0.0, 1e-6);
    CHECK_NEAR(c[1], 0.25, 1e-6);
    CHECK_NEAR(c[2], 0.0, 1e-6);
    /* no depth left: only direct light, which is black here */
    trace_at(s, (float)-sin(below), 0, (float)-cos(below), (float)sin(below),
             0, (float)cos(below), 0, c);
    CHECK(c[0] == 0.0f && c[1] == 0.0f && c[2] == 0.0f);
    rt_scene_free(s);
}

TEST(glass_box_passes_background)
{
    /* ior 1.5, no reflection: a straight ray through both faces sees the
     * background at full strength, and with depth 1 it dies inside */
    const char *j =
        "{\"camera\": {\"position\": [0, 0, 5], \"look_at\": [0, 0, 0], \"up\": [0, 1, 0]},"
        " \"render\": {\"background\": [0.2, 0.4, 0.8]},"
        " \"objects\": [{\"type\": \"box\", \"size\": [1, 1, 1],"
        "   \"material\": {\"diffuse_color\": [0, 0, 0], \"specular_color\": [0, 0, 0],"
        "                  \"transmission\": 1, \"ior\": 1.5}}]}";
    rt_scene *s = load(j);
    CHECK(s);
    if (!s)
        return;
    float c[3];
    trace_at(s, 0.1f, 0.1f, 5, 0, 0, -1, 2, c);
    CHECK_NEAR(c[0], 0.2, 1e-6);
    CHECK_NEAR(c[2], 0.8, 1e-6);
    trace_at(s, 0.1f, 0.1f, 5, 0, 0, -1, 1, c);
    CHECK_NEAR(c[2], 0.0, 1e-6);
    rt_scene_free(s);
}

/* A plane and a sphere at scale k, lit from the camera's own position, so
 * that every point the camera sees is lit: a black pixel can only be a
 * surface shadowing itself ("acne" from a too small ray offset). */
static int acne_pixels(double k)
{
    char j[2048];
    snprintf(j, sizeof j,
        "{\"render\": {\"width\": 48, \"height\": 48, \"depth\": 2,"
        "             \"background\": [0, 0, 1]},"
        " \"camera\": {\"position\": [%.9g, %.9g, %.9g], \"look_at\": [%.9g, %.9g, 0], \"up\": [0, 1, 0], \"fov\": 60},"
        " \"lights\": [{\"position\": [%.9g, %.9g, %.9g], \"energy\": %.9g}],"
        " \"objects\": ["
        "  {\"type\": \"plane\", \"size\": [%.9g, %.9g], \"transform\": {\"translate\": [%.9g, %.9g, 0]},"
        "   \"material\": {\"diffuse_color\": [1, 0, 0], \"specular_color\": [0, 0, 0], \"mirror_reflectivity\": 0.5}},"
        "  {\"type\": \"sphere\", \"center\": [%.9g, %.9g, %.9g], \"radius\": %.9g,"
        "   \"material\": {\"diffuse_color\": [1, 0, 0], \"specular_color\": [0, 0, 0], \"mirror_reflectivity\": 0.5}}]}",
        3 * k + 7 * k, 2 * k + 5 * k, 6 * k, 7 * k, 5 * k,
        3 * k + 7 * k, 2 * k + 5 * k, 6 * k, 100.0,
        40 * k, 40 * k, 7 * k, 5 * k,
        7 * k, 5 * k, 1.0 * k, 1.0 * k);
    rt_scene *s = load(j);
    if (!s)
        return -1;
    float px[48 * 48 * 4];
    rt_render_tile(s, 0, 0, 48, 48, px, NULL, NULL);
    int bad = 0;
    for (int i = 0; i < 48 * 48; i++)
        if (px[4 * i] <= 0.0f && px[4 * i + 2] <= 0.0f)
            bad++;
    rt_scene_free(s);
    return bad;
}

TEST(no_acne_at_any_scale)
{
    /* the seed's scale (tens of units) and far beyond either way */
    const double scales[] = {1e-3, 1.0, 40.0, 1e3, 1e5};
    for (size_t i = 0; i < sizeof scales / sizeof scales[0]; i++) {
        int bad = acne_pixels(scales[i]);
        if (bad != 0)
            fprintf(stderr, "scale %g: %d acne pixels\n", scales[i], bad);
        CHECK(bad == 0);
    }
}

int main(void)
{
    RUN(reflection_direction);
    RUN(refraction_direction);
    RUN(tir_threshold);
    RUN(schlick_limits);
    RUN(blinn_phong_peak);
    RUN(inverse_square_falloff);
    RUN(shadowed_point_gets_only_ambient);
    RUN(diffuse_sphere_centre_pixel);
    RUN(total_internal_reflection_and_refraction);
    RUN(glass_box_passes_background);
    RUN(no_acne_at_any_scale);
    return test_summary("test_shade");
}
