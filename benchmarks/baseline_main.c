/* The hand-written C baseline as its own process: read a parameter file, run the closed loop
 * of baseline.c, write its trace (states, signals, aggregates: raw doubles) to a file, exit.
 *
 *     baseline_main PARAMS.txt OUT.bin
 *
 * PARAMS.txt (written by benchmarks/baseline_c.py, whitespace-separated numbers):
 *   n dt sample_every n_chunks
 *   order[n] ptr[n+1] nnz idx[nnz] w[nnz] b[n]
 *   J lo hi kth kom pth pom h1 h2 g0 g1 g2   (3 numbers each)
 *   x0[30 n]
 * This is what a user of a hand-written simulator pays end to end: process start, the loop,
 * the output written to disk. Build: gcc -O3 -ffp-contract=off baseline_main.c -lm
 * (baseline.c is included: one translation unit, as symform's generated code is).
 */
#include <stdio.h>
#include <stdlib.h>
#include "baseline.c"

static double rd(FILE *f) { double v; if (fscanf(f, "%lf", &v) != 1) { fprintf(stderr, "bad params\n"); exit(2); } return v; }

int main(int argc, char **argv)
{
    if (argc != 3) { fprintf(stderr, "usage: %s PARAMS.txt OUT.bin\n", argv[0]); return 2; }
    FILE *f = fopen(argv[1], "r");
    if (!f) { perror(argv[1]); return 2; }
    loop_t L;
    const int n = (int)rd(f);
    const double dt = rd(f);
    const long every = (long)rd(f), n_chunks = (long)rd(f);
    int *order = malloc(sizeof(int) * n), *ptr = malloc(sizeof(int) * (n + 1));
    for (int i = 0; i < n; ++i) order[i] = (int)rd(f);
    for (int i = 0; i <= n; ++i) ptr[i] = (int)rd(f);
    const int nnz = (int)rd(f);
    int *idx = malloc(sizeof(int) * (nnz + 1));
    double *w = malloc(sizeof(double) * (nnz + 1)), *b = malloc(sizeof(double) * n);
    for (int k = 0; k < nnz; ++k) idx[k] = (int)rd(f);
    for (int k = 0; k < nnz; ++k) w[k] = rd(f);
    for (int i = 0; i < n; ++i) b[i] = rd(f);
    L.n = n; L.order = order; L.ptr = ptr; L.idx = idx; L.w = w; L.b = b;
    double *fields[] = {L.J, L.lo, L.hi, L.kth, L.kom, L.pth, L.pom, L.h1, L.h2, L.g0, L.g1, L.g2};
    for (int k = 0; k < 12; ++k) for (int a = 0; a < 3; ++a) fields[k][a] = rd(f);
    const long nx = (long)NX * n, nsig = (long)NSIG * n + NSHARED;
    double *x = malloc(sizeof(double) * nx);
    for (long q = 0; q < nx; ++q) x[q] = rd(f);
    fclose(f);
    double *xs = malloc(sizeof(double) * (n_chunks + 1) * nx);
    double *sigs = malloc(sizeof(double) * n_chunks * nsig);
    double *aggs = malloc(sizeof(double) * n_chunks * NAGG * n);
    double *work = malloc(sizeof(double) * baseline_work_size(n));
    const int rc = baseline_run(&L, x, dt, every, n_chunks, xs, sigs, aggs, work);
    FILE *o = fopen(argv[2], "wb");
    if (!o) { perror(argv[2]); return 2; }
    fwrite(xs, sizeof(double), (size_t)((n_chunks + 1) * nx), o);
    fwrite(sigs, sizeof(double), (size_t)(n_chunks * nsig), o);
    fwrite(aggs, sizeof(double), (size_t)(n_chunks * NAGG * n), o);
    fclose(o);
    return rc;
}
