/* The Embree anchor of `rayfarm bench --only rays`: the same triangles and the same two
 * ray sets (exported by `rayfarm bench --only rays --export-rays DIR`), traced one ray
 * at a time on one thread with rtcIntersect1 (closest hit) and rtcOccluded1 (any hit).
 * Build (Debian's libembree-dev, Embree 3):
 *
 *   cc -O3 -march=native -o /tmp/embree_rays bench/anchors/embree_rays.c -lembree3 -lm
 *   /tmp/embree_rays DIR [REPEAT]
 *
 * It prints, for each build quality and ray set, Mrays/s and the share of rays that hit
 * (or are occluded): the shares must equal rayfarm's, which shows the two traced the
 * same rays through the same triangles.
 */
#include <embree3/rtcore.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

static float *load(const char *dir, const char *name, size_t per, size_t *count) {
    char path[4096];
    snprintf(path, sizeof path, "%s/%s", dir, name);
    FILE *f = fopen(path, "rb");
    if (!f) {
        fprintf(stderr, "embree_rays: cannot open %s (run rayfarm bench --only rays --export-rays %s)\n", path, dir);
        exit(1);
    }
    fseek(f, 0, SEEK_END);
    long bytes = ftell(f);
    fseek(f, 0, SEEK_SET);
    if (bytes <= 0 || bytes % (long)(per * sizeof(float)) != 0) {
        fprintf(stderr, "embree_rays: %s: %ld bytes is not a whole number of %zu-float records\n", path, bytes, per);
        exit(1);
    }
    float *data = malloc((size_t)bytes);
    if (!data || fread(data, 1, (size_t)bytes, f) != (size_t)bytes) {
        fprintf(stderr, "embree_rays: cannot read %s\n", path);
        exit(1);
    }
    fclose(f);
    *count = (size_t)bytes / (per * sizeof(float));
    return data;
}

static double now(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return t.tv_sec + t.tv_nsec * 1e-9;
}

static void set_ray(struct RTCRay *r, const float *o) {
    r->org_x = o[0];
    r->org_y = o[1];
    r->org_z = o[2];
    r->dir_x = o[3];
    r->dir_y = o[4];
    r->dir_z = o[5];
    r->tnear = 0.0f;
    r->tfar = INFINITY;
    r->time = 0.0f;
    r->mask = 0xffffffffu;
    r->id = 0;
    r->flags = 0;
}

static size_t closest(RTCScene s, const float *rays, size_t n) {
    struct RTCIntersectContext ctx;
    rtcInitIntersectContext(&ctx);
    size_t hits = 0;
    for (size_t i = 0; i < n; i++) {
        struct RTCRayHit rh;
        set_ray(&rh.ray, rays + 6 * i);
        rh.hit.geomID = RTC_INVALID_GEOMETRY_ID;
        rh.hit.instID[0] = RTC_INVALID_GEOMETRY_ID;
        rtcIntersect1(s, &ctx, &rh);
        hits += rh.hit.geomID != RTC_INVALID_GEOMETRY_ID;
    }
    return hits;
}

static size_t any(RTCScene s, const float *rays, size_t n) {
    struct RTCIntersectContext ctx;
    rtcInitIntersectContext(&ctx);
    size_t occluded = 0;
    for (size_t i = 0; i < n; i++) {
        struct RTCRay r;
        set_ray(&r, rays + 6 * i);
        rtcOccluded1(s, &ctx, &r);
        occluded += r.tfar < 0.0f;
    }
    return occluded;
}

int main(int argc, char **argv) {
    if (argc < 2) {
        fprintf(stderr, "usage: embree_rays DIR [REPEAT]\n");
        return 2;
    }
    int repeat = argc > 2 ? atoi(argv[2]) : 3;
    size_t ntri, na, nb;
    float *tri = load(argv[1], "triangles.f32", 9, &ntri);
    float *sets[2] = {load(argv[1], "rays-a.f32", 6, &na), load(argv[1], "rays-b.f32", 6, &nb)};
    size_t counts[2] = {na, nb};
    const char *names[2] = {"(a) uniform in bounds", "(b) from surfaces"};
    RTCDevice dev = rtcNewDevice("threads=1");
    if (!dev) {
        fprintf(stderr, "embree_rays: rtcNewDevice failed\n");
        return 1;
    }
    printf("Embree %d.%d.%d, %zu triangles, %zu + %zu rays, one thread, best of %d\n",
           RTC_VERSION_MAJOR, RTC_VERSION_MINOR, RTC_VERSION_PATCH, ntri, na, nb, repeat);
    enum RTCBuildQuality qualities[2] = {RTC_BUILD_QUALITY_MEDIUM, RTC_BUILD_QUALITY_HIGH};
    const char *qnames[2] = {"medium", "high"};
    for (int q = 0; q < 2; q++) {
        double t0 = now();
        RTCScene scene = rtcNewScene(dev);
        rtcSetSceneBuildQuality(scene, qualities[q]);
        RTCGeometry g = rtcNewGeometry(dev, RTC_GEOMETRY_TYPE_TRIANGLE);
        rtcSetGeometryBuildQuality(g, qualities[q]);
        float *vb = rtcSetNewGeometryBuffer(g, RTC_BUFFER_TYPE_VERTEX, 0, RTC_FORMAT_FLOAT3,
                                            3 * sizeof(float), 3 * ntri);
        unsigned *ib = rtcSetNewGeometryBuffer(g, RTC_BUFFER_TYPE_INDEX, 0, RTC_FORMAT_UINT3,
                                               3 * sizeof(unsigned), ntri);
        for (size_t i = 0; i < 9 * ntri; i++) vb[i] = tri[i];
        for (size_t i = 0; i < 3 * ntri; i++) ib[i] = (unsigned)i;
        rtcCommitGeometry(g);
        rtcAttachGeometry(scene, g);
        rtcReleaseGeometry(g);
        rtcCommitScene(scene);
        printf("build quality %s: built in %.2f s\n", qnames[q], now() - t0);
        for (int s = 0; s < 2; s++) {
            double best_c = INFINITY, best_a = INFINITY;
            size_t hits = 0, occ = 0;
            for (int r = 0; r < repeat; r++) {
                double t = now();
                hits = closest(scene, sets[s], counts[s]);
                double tc = now() - t;
                t = now();
                occ = any(scene, sets[s], counts[s]);
                double ta = now() - t;
                if (tc < best_c) best_c = tc;
                if (ta < best_a) best_a = ta;
            }
            printf("  %-24s closest-hit %6.2f Mrays/s (%4.1f%% hit)   any-hit %6.2f Mrays/s (%4.1f%% occluded)\n",
                   names[s], counts[s] / best_c / 1e6, 100.0 * hits / counts[s],
                   counts[s] / best_a / 1e6, 100.0 * occ / counts[s]);
        }
        rtcReleaseScene(scene);
    }
    rtcReleaseDevice(dev);
    return 0;
}
