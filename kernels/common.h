/* Shared by every kernel file: the host (stmcl/engine/opencl_devices.py:kernel_source) puts this
 * text in front of each .cl source, so no include path is needed and the build cache keys on it.
 *
 * PoCL 3.0 (CPU) leaves vload8/vstore8/min as out-of-line calls, which spills every
 * accumulator around them: load/store 8 consecutive floats element-wise instead (LLVM merges
 * them into one unaligned vector move), and use a ternary for min and max. */
#define LD8(p) ((float8)((p)[0], (p)[1], (p)[2], (p)[3], (p)[4], (p)[5], (p)[6], (p)[7]))
#define ST8(v, p) { (p)[0] = (v).s0; (p)[1] = (v).s1; (p)[2] = (v).s2; (p)[3] = (v).s3; \
                    (p)[4] = (v).s4; (p)[5] = (v).s5; (p)[6] = (v).s6; (p)[7] = (v).s7; }
#define IMIN(a, b) ((a) < (b) ? (a) : (b))
#define IMAX(a, b) ((a) > (b) ? (a) : (b))
/* 8 lanes of type8 (float8, int8) gathered from p at the int8 offsets idx */
#define GATHER_AS(type8, p, idx) ((type8)((p)[(idx).s0], (p)[(idx).s1], (p)[(idx).s2], (p)[(idx).s3], \
                                          (p)[(idx).s4], (p)[(idx).s5], (p)[(idx).s6], (p)[(idx).s7]))
#define GATHER8(p, idx) GATHER_AS(float8, p, idx)
#define GATHER8I(p, idx) GATHER_AS(int8, p, idx)
