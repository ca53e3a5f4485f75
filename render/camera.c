/*
 * camera.c -- camera rays and where inside a pixel they start.
 *
 * Owns the pinhole camera model (horizontal fit, looking down local -Z) and
 * the per-pixel sample generator. Samples depend only on the pixel and the
 * scene seed: that is what makes the image bit-identical however tiles are
 * scheduled. Knows nothing of intersection or shading.
 */
#include "rt.h"

void camera_ray(const rt_camera *c, int width, int height,
                float px, float py, vec3 *o, vec3 *dir)
{
    float t = c->tan_half_fov_x;
    float x = (2.0f * px / (float)width - 1.0f) * t;
    float y = (1.0f - 2.0f * py / (float)height) * t * (float)height / (float)width;
    /* camera space (x, y, -1) to world: columns of rot are right, up, back */
    vec3 d = v3(c->rot[0][0] * x + c->rot[0][1] * y - c->rot[0][2],
                c->rot[1][0] * x + c->rot[1][1] * y - c->rot[1][2],
                c->rot[2][0] * x + c->rot[2][1] * y - c->rot[2][2]);
    *o = c->pos;
    *dir = v3_norm(d);
}

/* splitmix64 finaliser: spreads nearby pixel coordinates to unrelated
 * generator states. */
static uint64_t mix64(uint64_t z)
{
    z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ull;
    z = (z ^ (z >> 27)) * 0x94d049bb133111ebull;
    return z ^ (z >> 31);
}

void rng_seed(rt_rng *r, uint32_t px, uint32_t py, uint32_t seed)
{
    uint64_t key = ((uint64_t)py << 32) | px;
    r->state = mix64(key ^ mix64(seed + 0x9e3779b97f4a7c15ull));
    r->inc = (mix64(key + 0x632be59bd9b4e019ull) << 1) | 1u;
    rng_next(r);
}

/* PCG32 (O'Neill): 64-bit LCG state, xorshift-rotate output. */
uint32_t rng_next(rt_rng *r)
{
    uint64_t old = r->state;
    r->state = old * 6364136223846793005ull + r->inc;
    uint32_t xs = (uint32_t)(((old >> 18) ^ old) >> 27);
    uint32_t rot = (uint32_t)(old >> 59);
    return (xs >> rot) | (xs << ((32u - rot) & 31u));
}

float rng_float(rt_rng *r)
{
    /* 24 random bits: exactly representable, strictly below 1 */
    return (float)(rng_next(r) >> 8) * (1.0f / 16777216.0f);
}

/*
 * n == 1: the pixel centre, as the seed renders one ray per pixel.
 * n a perfect square: a k x k grid, one jittered point per cell.
 * otherwise: n-rooks (Latin hypercube) -- one point per row and column
 * stratum, columns shuffled -- which stratifies both axes for any n.
 */
void camera_samples(rt_rng *r, int n, float *xy)
{
    if (n == 1) {
        xy[0] = xy[1] = 0.5f;
        return;
    }
    int k = 1;
    while ((k + 1) * (k + 1) <= n)
        k++;
    if (k * k == n) {
        float inv = 1.0f / (float)k;
        for (int j = 0; j < k; j++)
            for (int i = 0; i < k; i++) {
                float *p = xy + 2 * (j * k + i);
                p[0] = ((float)i + rng_float(r)) * inv;
                p[1] = ((float)j + rng_float(r)) * inv;
            }
        return;
    }
    float inv = 1.0f / (float)n;
    for (int i = 0; i < n; i++) {
        xy[2 * i] = ((float)i + rng_float(r)) * inv;
        xy[2 * i + 1] = ((float)i + rng_float(r)) * inv;
    }
    /* Fisher-Yates over the y coordinates pairs them with random x strata */
    for (int i = n - 1; i > 0; i--) {
        int j = (int)(rng_next(r) % (uint32_t)(i + 1));
        float t = xy[2 * i + 1];
        xy[2 * i + 1] = xy[2 * j + 1];
        xy[2 * j + 1] = t;
    }
}
