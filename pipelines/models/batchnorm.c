/* Training step of J parallel Linear → BatchNorm (→ ReLU) layers on feature-major activations,
   around the two matrix products torch.bmm does well (z = W h and dL/dh = Wᵀ dL/dz).

   bn_forward:   batch statistics per channel, y = γ x̂ + β (ReLU), running statistics.
   lbn_backward: dL/dz from dL/dy (BatchNorm backward), dL/dγ, dL/dβ, and dL/dW = dL/dz hᵀ, a
                 product over the long batch axis that torch.bmm does 2-3x slower here.

   Shapes: h [J, in, B] with any strides (the first layer reads the permuted window tensor), W
   [J, out, in], z and y [J·out, B] (one row per channel). The Linear bias is left out of z (the
   batch mean cancels it); it enters only the running mean.

   Work is split into tasks whose results never depend on the number of threads: BatchNorm per
   channel row, and dL/dW as per-(joint, chunk of CHUNK windows) partial sums added in chunk
   order. Each chunk is copied into zero-padded local buffers so that the inner loops run on
   whole vectors of VL floats.

   Built and loaded by pipelines/models/native.py; pipelines/models/nn.py holds the torch reference. */
#include <math.h>
#include <omp.h>
#include <stdint.h>
#include <string.h>

#define VL 8
#define CHUNK 256
typedef float vf __attribute__((vector_size(VL * sizeof(float))));
typedef float vfu __attribute__((vector_size(VL * sizeof(float)), aligned(sizeof(float))));

static inline vf load(const float *p) { return *(const vfu *)p; }
static inline float hsum(vf v) { float s = 0.f; for (int l = 0; l < VL; l++) s += v[l]; return s; }

/* Copy rows [rows, n] of src (element (r, t) at src + r*s_row + t*s_col) into dst [rows, CHUNK], zero-padded. */
static void gather(float *dst, const float *src, int64_t rows, int64_t n, int64_t s_row, int64_t s_col)
{
    if (n < CHUNK) memset(dst, 0, sizeof(float) * rows * CHUNK);
    if (s_col == 1) {
        for (int64_t r = 0; r < rows; r++) memcpy(dst + r * CHUNK, src + r * s_row, sizeof(float) * n);
    } else {
        for (int64_t t = 0; t < n; t++)
            for (int64_t r = 0; r < rows; r++) dst[r * CHUNK + t] = src[r * s_row + t * s_col];
    }
}

/* part[o, i] = Σ_t dz[o, t] h[i, t] over one chunk (both local, zero-padded); 3 × 4 blocks of (o, i). */
static void outer_sum(float *part, const float *dz, const float *hb, int64_t n_out, int64_t n_in)
{
    int64_t o = 0;
    for (; o + 3 <= n_out; o += 3) {
        int64_t i = 0;
        for (; i + 4 <= n_in; i += 4) {
            vf acc[12] = {{0}};
            for (int64_t t = 0; t < CHUNK; t += VL) {
                vf d0 = load(dz + o * CHUNK + t), d1 = load(dz + (o + 1) * CHUNK + t),
                   d2 = load(dz + (o + 2) * CHUNK + t);
                for (int q = 0; q < 4; q++) {
                    vf x = load(hb + (i + q) * CHUNK + t);
                    acc[q] += d0 * x; acc[4 + q] += d1 * x; acc[8 + q] += d2 * x;
                }
            }
            for (int p = 0; p < 3; p++)
                for (int q = 0; q < 4; q++) part[(o + p) * n_in + i + q] = hsum(acc[4 * p + q]);
        }
        for (; i < n_in; i++)
            for (int p = 0; p < 3; p++) {
                vf acc = {0};
                for (int64_t t = 0; t < CHUNK; t += VL) acc += load(dz + (o + p) * CHUNK + t) * load(hb + i * CHUNK + t);
                part[(o + p) * n_in + i] = hsum(acc);
            }
    }
    for (; o < n_out; o++)
        for (int64_t i = 0; i < n_in; i++) {
            vf acc = {0};
            for (int64_t t = 0; t < CHUNK; t += VL) acc += load(dz + o * CHUNK + t) * load(hb + i * CHUNK + t);
            part[o * n_in + i] = hsum(acc);
        }
}

/* Windows per chunk; the caller sizes scratch and work with it. */
int64_t lbn_chunk(void) { return CHUNK; }

static inline int64_t chunk_len(int64_t B, int64_t k) { return B - k * CHUNK < CHUNK ? B - k * CHUNK : CHUNK; }

/* z [C, B] (= W h from torch.bmm, without the bias) → y [C, B]; mean, biased var, rstd [C]; running
   statistics updated in place (the bias enters the running mean, the unbiased variance the running var). */
void bn_forward(int64_t C, int64_t B, const float *z, const float *gamma, const float *beta, const float *bias,
                int relu, float eps, float momentum, float *y, float *mean, float *var, float *rstd,
                float *running_mean, float *running_var, int nthreads)
{
    #pragma omp parallel for num_threads(nthreads) schedule(static)
    for (int64_t c = 0; c < C; c++) {
        const float *zr = z + c * B;
        float *yr = y + c * B;
        float s = 0.f;
        #pragma omp simd reduction(+:s)
        for (int64_t b = 0; b < B; b++) s += zr[b];
        float mu = s / (float)B, q = 0.f;
        #pragma omp simd reduction(+:q)
        for (int64_t b = 0; b < B; b++) { float d = zr[b] - mu; q += d * d; }
        float v = q / (float)B, r = 1.f / sqrtf(v + eps), g = gamma[c], bt = beta[c];
        if (relu) {
            #pragma omp simd
            for (int64_t b = 0; b < B; b++) { float o = g * ((zr[b] - mu) * r) + bt; yr[b] = o > 0.f ? o : 0.f; }
        } else {
            #pragma omp simd
            for (int64_t b = 0; b < B; b++) yr[b] = g * ((zr[b] - mu) * r) + bt;
        }
        mean[c] = mu; var[c] = v; rstd[c] = r;
        running_mean[c] += momentum * (mu + bias[c] - running_mean[c]);
        running_var[c] += momentum * (v * ((float)B / (float)(B - 1)) - running_var[c]);
    }
}

/* One channel of the BatchNorm backward: dz from dy (zero where the ReLU clamped), dγ, dβ. */
static void bn_backward_row(float *dz, const float *z, const float *y, const float *dy, int64_t B, float mu,
                            float r, float gamma, int relu, float *d_gamma, float *d_beta)
{
    float sb = 0.f, sg = 0.f;
    if (relu) {
        #pragma omp simd reduction(+:sb, sg)
        for (int64_t b = 0; b < B; b++) {
            float g = dy[b], d = y[b] > 0.f ? g : 0.f;
            sb += d; sg += d * ((z[b] - mu) * r);
        }
    } else {
        #pragma omp simd reduction(+:sb, sg)
        for (int64_t b = 0; b < B; b++) { sb += dy[b]; sg += dy[b] * ((z[b] - mu) * r); }
    }
    float k = gamma * r, mb = sb / (float)B, mg = sg / (float)B;
    if (relu) {
        #pragma omp simd
        for (int64_t b = 0; b < B; b++) {
            float g = dy[b], d = y[b] > 0.f ? g : 0.f;
            dz[b] = k * (d - mb - ((z[b] - mu) * r) * mg);
        }
    } else {
        #pragma omp simd
        for (int64_t b = 0; b < B; b++) dz[b] = k * (dy[b] - mb - ((z[b] - mu) * r) * mg);
    }
    *d_beta = sb;
    *d_gamma = sg;
}

/* dL/dz [J·out, B], dL/dW [J, out, in], dL/dγ, dL/dβ [J·out] from dL/dy. scratch holds
   J·ceil(B/CHUNK)·out·in floats (per-chunk partial sums of dL/dW), work nthreads·(in + out)·CHUNK
   floats (each thread's chunk buffers). dL/dh = Wᵀ dL/dz is left to torch.bmm. */
void lbn_backward(int64_t J, int64_t n_in, int64_t n_out, int64_t B, const float *h, int64_t sj, int64_t si,
                  int64_t sb, const float *z, const float *y, const float *mean, const float *rstd,
                  const float *gamma, const float *grad_y, int relu, float *grad_z, float *dW, float *grad_gamma,
                  float *grad_beta, float *scratch, float *work, int nthreads)
{
    int64_t nc = (B + CHUNK - 1) / CHUNK, C = J * n_out, per = n_out * n_in;
    #pragma omp parallel num_threads(nthreads)
    {
        #pragma omp for schedule(static)
        for (int64_t c = 0; c < C; c++)
            bn_backward_row(grad_z + c * B, z + c * B, y + c * B, grad_y + c * B, B, mean[c], rstd[c], gamma[c],
                            relu, grad_gamma + c, grad_beta + c);
        float *hb = work + omp_get_thread_num() * (n_in + n_out) * CHUNK, *db = hb + n_in * CHUNK;
        #pragma omp for schedule(static)
        for (int64_t task = 0; task < J * nc; task++) {
            int64_t k = task / J, j = task % J, n = chunk_len(B, k);  /* chunk-major: a chunk stays in cache */
            gather(hb, h + j * sj + k * CHUNK * sb, n_in, n, si, sb);
            gather(db, grad_z + j * n_out * B + k * CHUNK, n_out, n, B, 1);
            outer_sum(scratch + (j * nc + k) * per, db, hb, n_out, n_in);
        }
        #pragma omp for schedule(static)
        for (int64_t e = 0; e < J * per; e++) {
            int64_t j = e / per, w = e % per;
            float s = 0.f;
            for (int64_t k = 0; k < nc; k++) s += scratch[(j * nc + k) * per + w];
            dW[e] = s;
        }
    }
}
