/* Embree 3 anchor: BVH build time and primary-ray throughput on the same data as ours.
 *
 * Built and run by bench/embree_anchor.py (cc -O2 embree_anchor.c -lembree3 -lpthread).
 *
 *   embree_anchor build TRIS.f32 T QUALITY THREADS REPEATS
 *       TRIS.f32: T * 9 float32 (a triangle soup, corner-major). QUALITY: medium | high.
 *       Prints "build_s <s> <s> ..." with the rtcCommitScene wall time of each repeat (a fresh
 *       scene each time, one warm-up commit first so the thread pool is started), then
 *       "build_cpu_s ..." with the process CPU time of each (all threads).
 *   embree_anchor rays TRIS.f32 T DIRS.f32 W H OX OY OZ THREADS REPEATS
 *       DIRS.f32: H * W * 3 float32 primary directions (row-major pixels, as
 *       ssr_cl.camera.CameraMatrices.primary_directions gives them), origin (OX, OY, OZ).
 *       The scene is built at MEDIUM quality. Rays are traced in 4x4 pixel tiles with
 *       rtcIntersect16 (coherent context flag), tile rows split over THREADS pthreads.
 *       Prints "rays_s <s> ..." (wall time of each repeat) and "hits <n>".
 *
 * Exit status 2 with a one-line message on bad arguments, unreadable files or Embree errors.
 */
#include <embree3/rtcore.h>
#include <errno.h>
#include <pthread.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

static void die(const char *what) {
    fprintf(stderr, "embree_anchor: %s\n", what);
    exit(2);
}

static double now(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec + 1e-9 * ts.tv_nsec;
}

static double cpu_now(void) {
    struct timespec ts;
    clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &ts);
    return ts.tv_sec + 1e-9 * ts.tv_nsec;
}

static float *read_floats(const char *path, size_t n) {
    FILE *f = fopen(path, "rb");
    if (!f) die("cannot open input file");
    float *p = (float *)malloc(n * sizeof(float));
    if (!p) die("out of memory");
    if (fread(p, sizeof(float), n, f) != n) die("input file is shorter than stated");
    fclose(f);
    return p;
}

static void on_error(void *user, enum RTCError code, const char *msg) {
    (void)user;
    fprintf(stderr, "embree_anchor: Embree error %d: %s\n", (int)code, msg ? msg : "");
    exit(2);
}

static RTCDevice new_device(int threads) {
    char cfg[64];
    snprintf(cfg, sizeof cfg, "threads=%d,set_affinity=0", threads);
    RTCDevice dev = rtcNewDevice(cfg);
    if (!dev) die("rtcNewDevice failed");
    rtcSetDeviceErrorFunction(dev, on_error, NULL);
    return dev;
}

/* A scene over T triangles; returns the rtcCommitScene seconds through *commit_s. */
static RTCScene build_scene(RTCDevice dev, const float *tris, size_t T, enum RTCBuildQuality q,
                            double *commit_s, double *cpu_s) {
    RTCScene scene = rtcNewScene(dev);
    rtcSetSceneBuildQuality(scene, q);
    RTCGeometry g = rtcNewGeometry(dev, RTC_GEOMETRY_TYPE_TRIANGLE);
    rtcSetGeometryBuildQuality(g, q);
    float *v = (float *)rtcSetNewGeometryBuffer(g, RTC_BUFFER_TYPE_VERTEX, 0, RTC_FORMAT_FLOAT3,
                                                3 * sizeof(float), 3 * T);
    unsigned *idx = (unsigned *)rtcSetNewGeometryBuffer(g, RTC_BUFFER_TYPE_INDEX, 0,
                                                        RTC_FORMAT_UINT3, 3 * sizeof(unsigned), T);
    memcpy(v, tris, T * 9 * sizeof(float));
    for (size_t i = 0; i < 3 * T; i++) idx[i] = (unsigned)i;
    rtcCommitGeometry(g);
    rtcAttachGeometry(scene, g);
    rtcReleaseGeometry(g);
    double c0 = cpu_now(), t0 = now();
    rtcCommitScene(scene);
    *commit_s = now() - t0;
    *cpu_s = cpu_now() - c0;
    return scene;
}

typedef struct {
    RTCScene scene;
    const float *dirs;
    int w, h, row0, row1; /* tile rows [row0, row1) */
    float o[3];
    long hits;
} Job;

static void *trace_rows(void *arg) {
    Job *job = (Job *)arg;
    struct RTCIntersectContext ctx;
    rtcInitIntersectContext(&ctx);
    ctx.flags = RTC_INTERSECT_CONTEXT_FLAG_COHERENT;
    struct RTCRayHit16 rh __attribute__((aligned(64)));
    int valid[16] __attribute__((aligned(64)));
    long hits = 0;
    int tiles_x = (job->w + 3) / 4;
    for (int ty = job->row0; ty < job->row1; ty++) {
        for (int tx = 0; tx < tiles_x; tx++) {
            for (int k = 0; k < 16; k++) {
                int x = tx * 4 + (k & 3), y = ty * 4 + (k >> 2);
                int ok = x < job->w && y < job->h;
                valid[k] = ok ? -1 : 0;
                const float *d = ok ? job->dirs + 3 * ((size_t)y * job->w + x) : job->dirs;
                rh.ray.org_x[k] = job->o[0];
                rh.ray.org_y[k] = job->o[1];
                rh.ray.org_z[k] = job->o[2];
                rh.ray.dir_x[k] = d[0];
                rh.ray.dir_y[k] = d[1];
                rh.ray.dir_z[k] = d[2];
                rh.ray.tnear[k] = 0.0f;
                rh.ray.tfar[k] = 1e30f;
                rh.ray.time[k] = 0.0f;
                rh.ray.mask[k] = 0xFFFFFFFFu;
                rh.ray.id[k] = 0;
                rh.ray.flags[k] = 0;
                rh.hit.geomID[k] = RTC_INVALID_GEOMETRY_ID;
                rh.hit.instID[0][k] = RTC_INVALID_GEOMETRY_ID;
            }
            rtcIntersect16(valid, job->scene, &ctx, &rh);
            for (int k = 0; k < 16; k++)
                hits += valid[k] && rh.hit.geomID[k] != RTC_INVALID_GEOMETRY_ID;
        }
    }
    job->hits = hits;
    return NULL;
}

static enum RTCBuildQuality parse_quality(const char *s) {
    if (!strcmp(s, "medium")) return RTC_BUILD_QUALITY_MEDIUM;
    if (!strcmp(s, "high")) return RTC_BUILD_QUALITY_HIGH;
    die("quality must be medium or high");
    return RTC_BUILD_QUALITY_MEDIUM;
}

static long parse_int(const char *s, long lo, long hi, const char *name) {
    char *end;
    errno = 0;
    long v = strtol(s, &end, 10);
    if (errno || *end || v < lo || v > hi) {
        fprintf(stderr, "embree_anchor: bad %s: %s\n", name, s);
        exit(2);
    }
    return v;
}

int main(int argc, char **argv) {
    if (argc == 7 && !strcmp(argv[1], "build")) {
        size_t T = (size_t)parse_int(argv[3], 1, 1L << 30, "triangle count");
        enum RTCBuildQuality q = parse_quality(argv[4]);
        int threads = (int)parse_int(argv[5], 1, 256, "thread count");
        int repeats = (int)parse_int(argv[6], 1, 1000, "repeat count");
        float *tris = read_floats(argv[2], T * 9);
        RTCDevice dev = new_device(threads);
        double s, c, cpu[1000];
        rtcReleaseScene(build_scene(dev, tris, T < 1000 ? T : 1000, q, &s, &c)); /* warm-up */
        printf("build_s");
        for (int r = 0; r < repeats; r++) {
            RTCScene scene = build_scene(dev, tris, T, q, &s, &c);
            rtcReleaseScene(scene);
            printf(" %.6f", s);
            cpu[r] = c;
        }
        printf("\nbuild_cpu_s");
        for (int r = 0; r < repeats; r++) printf(" %.6f", cpu[r]);
        printf("\n");
        rtcReleaseDevice(dev);
        free(tris);
        return 0;
    }
    if (argc == 12 && !strcmp(argv[1], "rays")) {
        size_t T = (size_t)parse_int(argv[3], 1, 1L << 30, "triangle count");
        int w = (int)parse_int(argv[5], 1, 1 << 15, "width");
        int h = (int)parse_int(argv[6], 1, 1 << 15, "height");
        float o[3] = {strtof(argv[7], NULL), strtof(argv[8], NULL), strtof(argv[9], NULL)};
        int threads = (int)parse_int(argv[10], 1, 64, "thread count");
        int repeats = (int)parse_int(argv[11], 1, 1000, "repeat count");
        float *tris = read_floats(argv[2], T * 9);
        float *dirs = read_floats(argv[4], (size_t)w * h * 3);
        RTCDevice dev = new_device(threads);
        double s, c;
        RTCScene scene = build_scene(dev, tris, T, RTC_BUILD_QUALITY_MEDIUM, &s, &c);
        int tiles_y = (h + 3) / 4;
        Job jobs[64];
        pthread_t tid[64];
        long hits = 0;
        printf("rays_s");
        for (int r = -1; r < repeats; r++) { /* r = -1: warm-up */
            double t0 = now();
            for (int i = 0; i < threads; i++) {
                jobs[i] = (Job){scene, dirs, w, h, tiles_y * i / threads,
                                tiles_y * (i + 1) / threads, {o[0], o[1], o[2]}, 0};
                if (pthread_create(&tid[i], NULL, trace_rows, &jobs[i])) die("pthread_create failed");
            }
            hits = 0;
            for (int i = 0; i < threads; i++) {
                pthread_join(tid[i], NULL);
                hits += jobs[i].hits;
            }
            double dt = now() - t0;
            if (r >= 0) printf(" %.6f", dt);
        }
        printf("\nhits %ld\n", hits);
        rtcReleaseScene(scene);
        rtcReleaseDevice(dev);
        free(tris);
        free(dirs);
        return 0;
    }
    die("usage: embree_anchor build TRIS T medium|high THREADS REPEATS | "
        "rays TRIS T DIRS W H OX OY OZ THREADS REPEATS");
    return 2;
}
