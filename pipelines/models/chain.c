/* Training step of a whole chain of Linear → BatchNorm (→ ReLU) layers and a Linear head (the MNN:
   four joint layers of J = 6 modules, then the concatenate network of J = 1) in one call per direction.

   Why: a layer-by-layer step makes several passes over every layer's activations (product, batch
   statistics, normalisation; in backward BatchNorm, dL/dW, dL/dh) and, at the MNN's sizes, many
   small torch calls. Here each layer is one pass over the batch in each direction: the batch is cut
   into tasks of TASK windows, and a task's work on one layer (its input rebuilt from the previous
   layer's saved product z and batch statistics, the product, the statistics; in backward dL/dz,
   dL/dW, dL/dh and the previous layer's BatchNorm sums) runs on buffers that stay in L1. Only the
   transposed windows, the pre-BatchNorm products z (forward) and dL/dy (backward) of each layer
   go through memory.
   BatchNorm needs the whole batch's statistics before the next layer can start, so layers are
   separated by a barrier and a merge.

   Layout: activations are stored task by task, [task, channel, LD] (joint j's output o is
   channel j·out + o; a row holds TASK windows and a vector of padding), so that a task's rows are
   contiguous. The windows are read with any strides ([batch, joints, features] as the data module
   gives them) and transposed once per task into such a block, which the backward reuses. Weights
   are used transposed, [J, in, out] (the caller's weight_t scratch, filled here), so that one
   joint's broadcasts come off one pointer. Layer l's joint j reads channels j·in … j·in + in − 1
   of layer l − 1, so the MNN's joint stage (6 × 1 outputs) feeds the concatenate network (1 × 6
   inputs) without a copy.

   Determinism: every reduction is per task, and tasks are merged in task order (BatchNorm moments
   by Chan's formula in double), so results do not depend on the number of threads.

   Built and loaded by pipelines/models/native.py with batchnorm.c; pipelines/models/nn.py holds the
   torch reference of the same function. */
#include <math.h>
#include <omp.h>
#include <stdint.h>
#include <string.h>

#define CV 16         /* floats per vector */
#define TASK 128      /* windows per task */
#define LD (TASK + CV) /* floats from one channel's row to the next in every task block and buffer: a
                          row stride of 2^k bytes would put rows 8 apart into one L1 set */
#define MAX_IN 32     /* inputs per joint a layer may have */
#define MAX_OUT 16    /* outputs per joint a layer (or the head) may have */
#define SLACK 4       /* rows of room past a buffer's last row (outer_sum reads whole blocks of rows) */
typedef float vf __attribute__((vector_size(CV * sizeof(float))));
typedef int32_t vi __attribute__((vector_size(CV * sizeof(float))));
typedef float vfu __attribute__((vector_size(CV * sizeof(float)), aligned(4)));  /* an unaligned vector */

typedef struct {
    int64_t joints, n_in, n_out, relu;
    const float *weight, *gamma, *beta, *bias;  /* W [J, out, in]; γ, β, the Linear bias [J·out] */
    float *weight_t;                            /* scratch [J, in, out] for Wᵀ */
    float *running_mean, *running_var;          /* [J·out], updated in place */
    float *z, *mean, *rstd;                     /* z [tasks, J·out, LD]; batch mean and 1/σ [J·out] */
    float *grad_weight, *grad_gamma, *grad_beta;
} chain_layer;

typedef struct {
    int64_t n_in, n_out;
    const float *weight, *bias;                 /* [out, in], [out] */
    float *weight_t;                            /* scratch [in, out] for Wᵀ */
    float *grad_weight, *grad_bias;
} chain_head;

typedef struct {                                /* window t, joint j, feature i at data + row(t)·sb + j·sj + i·si */
    const float *data;
    int64_t sb, sj, si;
    const int64_t *rows;                        /* row(t) = rows[t]; NULL: row(t) = t */
} chain_input;

/* The first float of window t. */
static inline const float *window_at(const chain_input *x, int64_t t) { return x->data + (x->rows ? x->rows[t] : t) * x->sb; }

int64_t chain_task(void) { return TASK; }
int64_t chain_ld(void) { return LD; }
int64_t chain_slack(void) { return SLACK; }
int64_t chain_max_in(void) { return MAX_IN; }
int64_t chain_max_out(void) { return MAX_OUT; }

static inline vf vload(const float *p) { return *(const vf *)p; }
static inline void vstore(float *p, vf v) { *(vf *)p = v; }
/* Σ of a vector's lanes as a tree of halves (16 → 8 → 4 → 2 → 1): a few vector adds, not sixteen
   scalar ones. __builtin_shufflevector (here, in the window transpose and in reduce16) needs GCC ≥ 12
   or clang; elsewhere, or built with -DCHAIN_PORTABLE, the same tree on an array and scalar
   transposes (same order of additions, same results), so that an older compiler still builds the library. */
#if defined(__clang__) || (defined(__GNUC__) && __GNUC__ >= 12 && !defined(CHAIN_PORTABLE))
#define CHAIN_SHUFFLE 1
#endif
#ifdef CHAIN_SHUFFLE
typedef float vf8 __attribute__((vector_size(8 * sizeof(float))));
typedef float vf4 __attribute__((vector_size(4 * sizeof(float))));
static inline float hsum(vf v)
{
    vf8 h8 = __builtin_shufflevector(v, v, 0, 1, 2, 3, 4, 5, 6, 7)
           + __builtin_shufflevector(v, v, 8, 9, 10, 11, 12, 13, 14, 15);
    vf4 h4 = __builtin_shufflevector(h8, h8, 0, 1, 2, 3) + __builtin_shufflevector(h8, h8, 4, 5, 6, 7);
    return (h4[0] + h4[2]) + (h4[1] + h4[3]);
}
#else
static inline float hsum(vf v)
{
    float a[CV];
    memcpy(a, &v, sizeof a);
    for (int w = CV / 2; w >= 2; w /= 2)
        for (int l = 0; l < w; l++) a[l] += a[l + w];
    return a[0] + a[1];
}
#endif
static inline vf keep_positive(vf v, vf g) { return (vf)((vi)g & (v > (vf){0})); } /* g where v > 0, else 0 */
static inline vf lane_mask(int64_t valid)
{
    vf m;
    for (int l = 0; l < CV; l++) m[l] = l < valid ? 1.f : 0.f;
    return m;
}
static inline int64_t task_len(int64_t B, int64_t task) { return B - task * TASK < TASK ? B - task * TASK : TASK; }
static inline int64_t whole_vectors(int64_t n) { return (n + CV - 1) / CV * CV; }

#ifdef CHAIN_SHUFFLE
/* r[0..15] (16 rows of 16 floats) transposed in registers: four stages, each swapping one bit of
   the row index with the same bit of the column index (off-diagonal blocks of 8, 4, 2, 1). */
static inline void transpose16(vf r[CV])
{
    for (int i = 0; i < 8; i++) {
        vf a = r[i], b = r[i + 8];
        r[i] = __builtin_shufflevector(a, b, 0, 1, 2, 3, 4, 5, 6, 7, 16, 17, 18, 19, 20, 21, 22, 23);
        r[i + 8] = __builtin_shufflevector(a, b, 8, 9, 10, 11, 12, 13, 14, 15, 24, 25, 26, 27, 28, 29, 30, 31);
    }
    for (int i = 0; i < CV; i++) {
        if (i & 4) continue;
        vf a = r[i], b = r[i + 4];
        r[i] = __builtin_shufflevector(a, b, 0, 1, 2, 3, 16, 17, 18, 19, 8, 9, 10, 11, 24, 25, 26, 27);
        r[i + 4] = __builtin_shufflevector(a, b, 4, 5, 6, 7, 20, 21, 22, 23, 12, 13, 14, 15, 28, 29, 30, 31);
    }
    for (int i = 0; i < CV; i++) {
        if (i & 2) continue;
        vf a = r[i], b = r[i + 2];
        r[i] = __builtin_shufflevector(a, b, 0, 1, 16, 17, 4, 5, 20, 21, 8, 9, 24, 25, 12, 13, 28, 29);
        r[i + 2] = __builtin_shufflevector(a, b, 2, 3, 18, 19, 6, 7, 22, 23, 10, 11, 26, 27, 14, 15, 30, 31);
    }
    for (int i = 0; i < CV; i += 2) {
        vf a = r[i], b = r[i + 1];
        r[i] = __builtin_shufflevector(a, b, 0, 16, 2, 18, 4, 20, 6, 22, 8, 24, 10, 26, 12, 28, 14, 30);
        r[i + 1] = __builtin_shufflevector(a, b, 1, 17, 3, 19, 5, 21, 7, 23, 9, 25, 11, 27, 13, 29, 15, 31);
    }
}
#endif

/* xt[j·n_in + i, t] = window (t0 + t)'s feature i of joint j (task k's block of the first layer's
   input, kept for the backward), zero past the n windows up to len. Windows whose features are
   contiguous go 16 windows × 16 rows at a time through an in-register transpose; the rest, and
   compilers without __builtin_shufflevector, one float at a time (a transpose: same values). */
static void transpose_input(float *xt, const chain_input *x, int64_t joints, int64_t n_in, int64_t t0, int64_t n,
                            int64_t len)
{
    int64_t rows = joints * n_in;
    if (x->si == 1 && x->sj == n_in) {
        int64_t tiled_t = 0, tiled_c = 0;
#ifdef CHAIN_SHUFFLE
        tiled_t = n / CV * CV, tiled_c = rows / CV * CV;
        for (int64_t t = 0; t < tiled_t; t += CV)
            for (int64_t c0 = 0; c0 < tiled_c; c0 += CV) {
                vf r[CV];
                for (int k = 0; k < CV; k++) r[k] = *(const vfu *)(window_at(x, t0 + t + k) + c0);
                transpose16(r);
                for (int k = 0; k < CV; k++) vstore(xt + (c0 + k) * LD + t, r[k]);
            }
#endif
        for (int64_t t = 0; t < n; t++) {
            const float *w = window_at(x, t0 + t);
            for (int64_t c = t < tiled_t ? tiled_c : 0; c < rows; c++) xt[c * LD + t] = w[c];
        }
    } else {
        for (int64_t t = 0; t < n; t++) {
            const float *w = window_at(x, t0 + t);
            for (int64_t j = 0; j < joints; j++)
                for (int64_t i = 0; i < n_in; i++) xt[(j * n_in + i) * LD + t] = w[j * x->sj + i * x->si];
        }
    }
    for (int64_t c = 0; c < rows; c++)
        for (int64_t t = n; t < len; t++) xt[c * LD + t] = 0.f;
}

/* Layer p's channel block of task k (channels LD floats apart). */
static inline float *block(const chain_layer *p, float *base, int64_t k) { return base + k * p->joints * p->n_out * LD; }

/* hb[i, t] = layer p's output (BatchNorm, ReLU) on its channel j·n_in + i, for task k's windows t < len. */
static void gather_hidden(float *hb, const chain_layer *p, int64_t j, int64_t n_in, int64_t k, int64_t len)
{
    const float *z = block(p, p->z, k);
    for (int64_t i = 0; i < n_in; i++) {
        int64_t r = j * n_in + i;
        float mu = p->mean[r], a = p->gamma[r] * p->rstd[r], b = p->beta[r];
        for (int64_t v = 0; v < len; v += CV) {
            vf y = (vload(z + r * LD + v) - mu) * a + b;
            vstore(hb + i * LD + v, p->relu ? keep_positive(y, y) : y);
        }
    }
}

/* Layer l's input for joint j in task k: a block of the transposed windows xt, or hb filled from layer l − 1. */
static const float *gather(float *hb, const chain_layer *layers, int64_t l, const float *xt, int64_t j, int64_t k,
                           int64_t len)
{
    if (l == 0) return xt + (k * layers[0].joints + j) * layers[0].n_in * LD;
    gather_hidden(hb, layers + l - 1, j, layers[l].n_in, k, len);
    return hb;
}

/* wt[j, i, o] = w[j, o, i]. */
static void transpose(float *wt, const float *w, int64_t joints, int64_t n_out, int64_t n_in)
{
    for (int64_t j = 0; j < joints; j++)
        for (int64_t o = 0; o < n_out; o++)
            for (int64_t i = 0; i < n_in; i++) wt[(j * n_in + i) * n_out + o] = w[(j * n_out + o) * n_in + i];
}

/* Every layer's and the head's Wᵀ (work shared among the threads; ends with a barrier). */
static void transpose_weights(int64_t n_layers, const chain_layer *layers, const chain_head *head)
{
    #pragma omp for schedule(static)
    for (int64_t l = 0; l <= n_layers; l++) {
        if (l < n_layers) transpose(layers[l].weight_t, layers[l].weight, layers[l].joints, layers[l].n_out, layers[l].n_in);
        else transpose(head->weight_t, head->weight, 1, head->n_out, head->n_in);
    }
}

/* Rows o < O of dst (LD apart) = W h on len windows; wt = Wᵀ [n_in, O], h = hb. */
static inline __attribute__((always_inline)) void products(const int O, const float *wt, int64_t n_in,
                                                           const float *hb, int64_t len, float *dst)
{
    for (int64_t v = 0; v < len; v += CV) {
        vf acc[MAX_OUT];
        #pragma GCC unroll 16
        for (int o = 0; o < O; o++) acc[o] = (vf){0};
        for (int64_t i = 0; i < n_in; i++) {
            vf h = vload(hb + i * LD + v);
            #pragma GCC unroll 16
            for (int o = 0; o < O; o++) acc[o] += h * wt[i * O + o];
        }
        #pragma GCC unroll 16
        for (int o = 0; o < O; o++) vstore(dst + o * LD + v, acc[o]);
    }
}

static void products_any(int64_t O, const float *wt, int64_t n_in, const float *hb, int64_t len, float *dst)
{
    switch (O) {
    case 15: products(15, wt, n_in, hb, len, dst); break;
    case 16: products(16, wt, n_in, hb, len, dst); break;
    case 2: products(2, wt, n_in, hb, len, dst); break;
    case 1: products(1, wt, n_in, hb, len, dst); break;
    default: products((int)O, wt, n_in, hb, len, dst); break;
    }
}

/* Lane k of the result = hsum(a[k]), with hsum's tree of additions (same bits), for 16 vectors at
   once: each stage adds the two halves of a pair of vectors' lanes and packs them into one. */
static inline vf reduce16(vf a[CV])
{
#ifdef CHAIN_SHUFFLE
    vf u[8], v[4], w[2];
    for (int i = 0; i < 8; i++)
        u[i] = __builtin_shufflevector(a[i], a[i + 8], 0, 1, 2, 3, 4, 5, 6, 7, 16, 17, 18, 19, 20, 21, 22, 23)
             + __builtin_shufflevector(a[i], a[i + 8], 8, 9, 10, 11, 12, 13, 14, 15, 24, 25, 26, 27, 28, 29, 30, 31);
    for (int i = 0; i < 4; i++)
        v[i] = __builtin_shufflevector(u[i], u[i + 4], 0, 1, 2, 3, 16, 17, 18, 19, 8, 9, 10, 11, 24, 25, 26, 27)
             + __builtin_shufflevector(u[i], u[i + 4], 4, 5, 6, 7, 20, 21, 22, 23, 12, 13, 14, 15, 28, 29, 30, 31);
    for (int i = 0; i < 2; i++)
        w[i] = __builtin_shufflevector(v[i], v[i + 2], 0, 1, 16, 17, 4, 5, 20, 21, 8, 9, 24, 25, 12, 13, 28, 29)
             + __builtin_shufflevector(v[i], v[i + 2], 2, 3, 18, 19, 6, 7, 22, 23, 10, 11, 26, 27, 14, 15, 30, 31);
    return __builtin_shufflevector(w[0], w[1], 0, 16, 2, 18, 4, 20, 6, 22, 8, 24, 10, 26, 12, 28, 14, 30)
         + __builtin_shufflevector(w[0], w[1], 1, 17, 3, 19, 5, 21, 7, 23, 9, 25, 11, 27, 13, 29, 15, 31);
#else
    vf s;
    for (int k = 0; k < CV; k++) s[k] = hsum(a[k]);
    return s;
#endif
}

/* part[o, i] = Σ_t dz[o, t] h[i, t] over len windows (rows LD apart; zero where a window is padding).
   Whole 4 × 4 blocks of (o, i): rows past n_out and n_in are read (the buffers have room) and
   their sums dropped, so that no (o, i) pair runs as a lone chain of dependent FMAs, and a block's
   16 sums are reduced together (`reduce16`). */
static void outer_sum(float *part, const float *dz, const float *hb, int64_t n_out, int64_t n_in, int64_t len)
{
    for (int64_t o = 0; o < n_out; o += 4)
        for (int64_t i = 0; i < n_in; i += 4) {
            vf acc[CV] = {{0}};
            for (int64_t t = 0; t < len; t += CV) {
                vf d[4], h[4];
                for (int p = 0; p < 4; p++) d[p] = vload(dz + (o + p) * LD + t);
                for (int q = 0; q < 4; q++) h[q] = vload(hb + (i + q) * LD + t);
                for (int p = 0; p < 4; p++)
                    for (int q = 0; q < 4; q++) acc[4 * p + q] += d[p] * h[q];
            }
            vf s = reduce16(acc);
            for (int p = 0; p < 4 && o + p < n_out; p++)
                for (int q = 0; q < 4 && i + q < n_in; q++) part[(o + p) * n_in + i + q] = s[4 * p + q];
        }
}

/* One task's (count, mean, M2) of each of `rows` rows of z (LD apart) over its n windows, in double. */
static void task_moments(const float *z, int64_t rows, int64_t n, int64_t len, double *out)
{
    vf last = lane_mask(n - (len - CV));
    for (int64_t r = 0; r < rows; r++) {
        const float *zr = z + r * LD;
        vf s = {0}, q = {0};
        for (int64_t v = 0; v < len; v += CV) s += v + CV == len ? vload(zr + v) * last : vload(zr + v);
        float m = hsum(s) / (float)n;
        for (int64_t v = 0; v < len; v += CV) {
            vf d = vload(zr + v) - m;
            if (v + CV == len) d *= last;
            q += d * d;
        }
        out[3 * r] = (double)n; out[3 * r + 1] = m; out[3 * r + 2] = hsum(q);
    }
}

/* Merge the tasks' moments of row r in task order (Chan et al.); set the batch statistics and
   update the running ones (the Linear bias enters the running mean, the unbiased variance the running var). */
static void merge_moments(const chain_layer *L, int64_t r, const double *moments, int64_t ntasks, int64_t C,
                          int64_t B, float eps, float momentum)
{
    double n = 0., mean = 0., m2 = 0.;
    for (int64_t k = 0; k < ntasks; k++) {
        const double *t = moments + 3 * (k * C + r);
        double total = n + t[0], delta = t[1] - mean;
        mean += delta * t[0] / total;
        m2 += t[2] + delta * delta * n * t[0] / total;
        n = total;
    }
    float mu = (float)mean, var = (float)(m2 / (double)B);
    L->mean[r] = mu;
    L->rstd[r] = 1.f / sqrtf(var + eps);
    L->running_mean[r] += momentum * (mu + L->bias[r] - L->running_mean[r]);
    L->running_var[r] += momentum * (var * ((float)B / (float)(B - 1)) - L->running_var[r]);
}

/* Forward: z and batch statistics of every layer (running statistics updated), logits [B, head out].
   moments holds ntasks·C·3 doubles for the widest layer. */
void chain_forward(int64_t n_layers, const chain_layer *layers, const chain_head *head, const chain_input *x,
                   float *xt, int64_t B, float eps, float momentum, float *logits, double *moments, int nthreads)
{
    int64_t ntasks = (B + TASK - 1) / TASK;
    #pragma omp parallel num_threads(nthreads)
    {
        float hb[(MAX_IN + SLACK) * LD] __attribute__((aligned(64)));
        float out[(MAX_OUT + SLACK) * LD] __attribute__((aligned(64)));
        transpose_weights(n_layers, layers, head);
        for (int64_t l = 0; l < n_layers; l++) {
            const chain_layer *L = layers + l;
            int64_t C = L->joints * L->n_out, per = L->n_out * L->n_in;
            #pragma omp for schedule(static)
            for (int64_t k = 0; k < ntasks; k++) {
                int64_t n = task_len(B, k), len = whole_vectors(n);
                if (l == 0) transpose_input(xt + k * L->joints * L->n_in * LD, x, L->joints, L->n_in, k * TASK, n, len);
                for (int64_t j = 0; j < L->joints; j++) {
                    const float *h = gather(hb, layers, l, xt, j, k, len);
                    float *z = block(L, L->z, k) + j * L->n_out * LD;
                    products_any(L->n_out, L->weight_t + j * per, L->n_in, h, len, z);
                    task_moments(z, L->n_out, n, len, moments + 3 * (k * C + j * L->n_out));
                }
            }
            #pragma omp for schedule(static)
            for (int64_t r = 0; r < C; r++) merge_moments(L, r, moments, ntasks, C, B, eps, momentum);
        }
        #pragma omp for schedule(static)
        for (int64_t k = 0; k < ntasks; k++) {
            int64_t t0 = k * TASK, n = task_len(B, k), len = whole_vectors(n);
            gather_hidden(hb, layers + n_layers - 1, 0, head->n_in, k, len);
            products_any(head->n_out, head->weight_t, head->n_in, hb, len, out);
            for (int64_t t = 0; t < n; t++)
                for (int64_t o = 0; o < head->n_out; o++)
                    logits[(t0 + t) * head->n_out + o] = out[o * LD + t] + head->bias[o];
        }
    }
}

/* dz[o, t] = dL/dz of layer L's joint j in task k from its dL/dy (dy, laid out as z), zero on padding. */
static void layer_dz(const chain_layer *L, int64_t j, float *dy, int64_t k, int64_t n, int64_t len, int64_t B,
                     float *dz)
{
    vf last = lane_mask(n - (len - CV));
    const float *zb = block(L, L->z, k), *gb = block(L, dy, k);
    for (int64_t o = 0; o < L->n_out; o++) {
        int64_t r = j * L->n_out + o;
        float mu = L->mean[r], rs = L->rstd[r], a = L->gamma[r] * rs, b = L->beta[r];
        float mb = L->grad_beta[r] / (float)B, mg = L->grad_gamma[r] / (float)B;
        for (int64_t v = 0; v < len; v += CV) {
            vf z = vload(zb + r * LD + v), g = vload(gb + r * LD + v), xhat = (z - mu) * rs;
            if (L->relu) g = keep_positive((z - mu) * a + b, g);
            vf d = (g - mb - xhat * mg) * a;
            vstore(dz + o * LD + v, v + CV == len ? d * last : d);
        }
    }
}

/* Layer p's rows i0 … i0 + m − 1 (m ≤ 4) of joint j in task k, as back_products reads and writes them. */
typedef struct {
    const float *w[4], *z[4], *h[4];  /* Wᵀ rows (n_out weights each), p's z rows, this layer's input rows */
    float *dy[4];                     /* dL/dy rows of p */
    vf mean[4], rstd[4], sb[4], sg[4];
    int m, relu;
} back_rows;

/* VB vectors of windows from v: dL/dy = Wᵀ dz on the rows, stored, and the rows' BatchNorm sums. */
static inline __attribute__((always_inline)) void back_step(const int O, const int VB, back_rows *r,
                                                            const float *dz, int64_t v)
{
    vf g[4][2];
    for (int q = 0; q < 4; q++) g[q][0] = g[q][1] = (vf){0};
    #pragma GCC unroll 16
    for (int o = 0; o < O; o++) {
        vf d0 = vload(dz + o * LD + v), d1 = VB > 1 ? vload(dz + o * LD + v + CV) : (vf){0};
        for (int q = 0; q < 4; q++) {
            float w = r->w[q][o];
            g[q][0] += d0 * w;
            if (VB > 1) g[q][1] += d1 * w;
        }
    }
    for (int b = 0; b < VB; b++)
        for (int q = 0; q < 4; q++) {
            if (q >= r->m) break;
            int64_t at = v + b * CV;
            vstore(r->dy[q] + at, g[q][b]);
            vf e = r->relu ? keep_positive(vload(r->h[q] + at), g[q][b]) : g[q][b];
            r->sb[q] += e;
            r->sg[q] += e * ((vload(r->z[q] + at) - r->mean[q]) * r->rstd[q]);
        }
}

/* dL/dy of layer p (channels j·n_in + i of dy_prev, laid out as p's z) = Wᵀ dz, and this task's sums
   for p's BatchNorm backward: Σ d and Σ d·x̂ per channel, d = dL/dy where p's ReLU passed (hb > 0).
   Four rows at a time over two vectors of windows: eight sums in registers per weight broadcast. */
static inline __attribute__((always_inline)) void back_products(const int O, const float *wt, int64_t n_in,
        const float *dz, const float *hb, const chain_layer *p, int64_t j, int64_t k, int64_t len,
        float *dy_prev, float *sums)
{
    const float *zb = block(p, p->z, k);
    float *gb = block(p, dy_prev, k);
    for (int64_t i0 = 0; i0 < n_in; i0 += 4) {
        back_rows r;
        r.m = n_in - i0 < 4 ? (int)(n_in - i0) : 4;
        r.relu = (int)p->relu;
        for (int q = 0; q < 4; q++) {
            int64_t i = i0 + (q < r.m ? q : 0), row = j * n_in + i;  /* rows past n_in repeat the first */
            r.w[q] = wt + i * O;
            r.z[q] = zb + row * LD;
            r.h[q] = hb + i * LD;
            r.dy[q] = gb + row * LD;
            r.mean[q] = (vf){0} + p->mean[row];
            r.rstd[q] = (vf){0} + p->rstd[row];
            r.sb[q] = r.sg[q] = (vf){0};
        }
        int64_t v = 0;
        for (; v + 2 * CV <= len; v += 2 * CV) back_step(O, 2, &r, dz, v);
        if (v < len) back_step(O, 1, &r, dz, v);
        for (int q = 0; q < r.m; q++) {
            sums[2 * (j * n_in + i0 + q)] = hsum(r.sb[q]);
            sums[2 * (j * n_in + i0 + q) + 1] = hsum(r.sg[q]);
        }
    }
}

static void back_products_any(int64_t O, const float *wt, int64_t n_in, const float *dz, const float *hb,
                              const chain_layer *p, int64_t j, int64_t k, int64_t len, float *dy_prev, float *sums)
{
    switch (O) {
    case 15: back_products(15, wt, n_in, dz, hb, p, j, k, len, dy_prev, sums); break;
    case 16: back_products(16, wt, n_in, dz, hb, p, j, k, len, dy_prev, sums); break;
    case 2: back_products(2, wt, n_in, dz, hb, p, j, k, len, dy_prev, sums); break;
    case 1: back_products(1, wt, n_in, dz, hb, p, j, k, len, dy_prev, sums); break;
    default: back_products((int)O, wt, n_in, dz, hb, p, j, k, len, dy_prev, sums); break;
    }
}

/* grad[e] = Σ_k parts[k·per + e] in task order, for e < count (sixteen e at a time). */
static void merge_parts(float *grad, const float *parts, int64_t ntasks, int64_t per, int64_t count)
{
    #pragma omp for schedule(static)
    for (int64_t e0 = 0; e0 < count; e0 += CV) {
        if (e0 + CV <= count) {
            vf s = {0};
            for (int64_t k = 0; k < ntasks; k++) s += *(const vfu *)(parts + k * per + e0);
            *(vfu *)(grad + e0) = s;
            continue;
        }
        for (int64_t e = e0; e < count; e++) {
            float s = 0.f;
            for (int64_t k = 0; k < ntasks; k++) s += parts[k * per + e];
            grad[e] = s;
        }
    }
}

/* Layer p's dL/dβ = Σ d and dL/dγ = Σ d·x̂ over the batch, from the tasks' sums (in task order). */
static void merge_sums(const chain_layer *p, const float *sums, int64_t ntasks, int64_t C)
{
    #pragma omp for schedule(static)
    for (int64_t r = 0; r < C; r++) {
        double sb = 0., sg = 0.;
        for (int64_t k = 0; k < ntasks; k++) { sb += sums[2 * (k * C + r)]; sg += sums[2 * (k * C + r) + 1]; }
        p->grad_beta[r] = (float)sb;
        p->grad_gamma[r] = (float)sg;
    }
}

/* Backward from dL/dlogits [B, head out] (contiguous): the head's dL/dW, dL/db and every layer's
   dL/dW, dL/dγ, dL/dβ. dy_a, dy_b: tasks·(widest C)·LD floats each; sums: tasks·(widest C)·2;
   parts: tasks·(largest J·out·in, or head out·(in + 1)). */
void chain_backward(int64_t n_layers, chain_layer *layers, const chain_head *head, const float *xt, int64_t B, const float *grad_logits, float *dy_a, float *dy_b, float *sums, float *parts,
                    int nthreads)
{
    int64_t ntasks = (B + TASK - 1) / TASK;
    #pragma omp parallel num_threads(nthreads)
    {
        float hb[(MAX_IN + SLACK) * LD] __attribute__((aligned(64)));
        float dz[(MAX_OUT + SLACK) * LD] __attribute__((aligned(64)));
        /* rows past a layer's own are read by outer_sum: keep them finite and normal (no denormal stalls) */
        memset(hb, 0, sizeof hb);
        memset(dz, 0, sizeof dz);
        const chain_layer *top = layers + n_layers - 1;
        int64_t top_c = top->joints * top->n_out, hper = head->n_out * head->n_in + head->n_out;
        transpose_weights(n_layers, layers, head);
        #pragma omp for schedule(static)
        for (int64_t k = 0; k < ntasks; k++) {
            int64_t t0 = k * TASK, n = task_len(B, k), len = whole_vectors(n);
            gather_hidden(hb, top, 0, head->n_in, k, len);
            memset(dz, 0, sizeof(float) * head->n_out * LD);
            for (int64_t t = 0; t < n; t++)
                for (int64_t o = 0; o < head->n_out; o++) dz[o * LD + t] = grad_logits[(t0 + t) * head->n_out + o];
            float *part = parts + k * hper;
            outer_sum(part, dz, hb, head->n_out, head->n_in, len);
            for (int64_t o = 0; o < head->n_out; o++) {
                vf s = {0};
                for (int64_t v = 0; v < len; v += CV) s += vload(dz + o * LD + v);
                part[head->n_out * head->n_in + o] = hsum(s);
            }
            back_products_any(head->n_out, head->weight_t, head->n_in, dz, hb, top, 0, k, len, dy_a,
                              sums + 2 * k * top_c);
        }
        merge_parts(head->grad_weight, parts, ntasks, hper, head->n_out * head->n_in);
        merge_parts(head->grad_bias, parts + head->n_out * head->n_in, ntasks, hper, head->n_out);
        merge_sums(top, sums, ntasks, top_c);
        for (int64_t l = n_layers - 1; l >= 0; l--) {
            chain_layer *L = layers + l;
            const chain_layer *p = l > 0 ? L - 1 : NULL;
            float *dy = (n_layers - 1 - l) % 2 ? dy_b : dy_a, *dy_prev = (n_layers - 1 - l) % 2 ? dy_a : dy_b;
            int64_t per = L->n_out * L->n_in, all = L->joints * per, prev_c = p ? p->joints * p->n_out : 0;
            #pragma omp for schedule(static)
            for (int64_t k = 0; k < ntasks; k++) {
                int64_t n = task_len(B, k), len = whole_vectors(n);
                for (int64_t j = 0; j < L->joints; j++) {
                    const float *h = gather(hb, layers, l, xt, j, k, len);
                    layer_dz(L, j, dy, k, n, len, B, dz);
                    outer_sum(parts + k * all + j * per, dz, h, L->n_out, L->n_in, len);
                    if (p)
                        back_products_any(L->n_out, L->weight_t + j * per, L->n_in, dz, h, p, j, k, len, dy_prev,
                                          sums + 2 * k * prev_c);
                }
            }
            merge_parts(L->grad_weight, parts, ntasks, all, all);
            if (p) merge_sums(p, sums, ntasks, prev_c);
        }
    }
}
