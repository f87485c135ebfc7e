/*
 * Test shim (host only, not firmware): the static inline primitives of
 * clutch_fixed.h given external linkage, so that the tests can call each one
 * through cffi and compare it with exact rational arithmetic.
 */
#include "clutch_fixed.h"

int64_t shim_shr_rnd(int64_t x, uint32_t s) { return cf_shr_rnd(x, s); }
int32_t shim_sat32(int64_t x, int32_t lo, int32_t hi) { return cf_sat32(x, lo, hi); }
int64_t shim_mul(int32_t a, int32_t b) { return cf_mul(a, b); }
int64_t shim_gain(int32_t x, int32_t c, uint32_t s) { return cf_gain(x, c, s); }
int32_t shim_lerp(int32_t a, int32_t b, int32_t w) { return cf_lerp(a, b, w); }
uint32_t shim_udiv_sat(uint32_t n, uint32_t d, uint32_t bits) { return cf_udiv_sat(n, d, bits); }
uint32_t shim_udiv64_sat(uint64_t n, uint32_t d, uint32_t bits) { return cf_udiv64_sat(n, d, bits); }
