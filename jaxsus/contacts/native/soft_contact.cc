// The exact contact (exact.py's `_jax_solve`) as an XLA CPU custom call, float64 and float32
// (each computed in its own precision, as the JAX solver is): per lane,
// the warm start from the step's Taylor predictor, the root of
// r(z) = C z^m + k_t z - k_t q on (0, q), the tire force W = k_t (q - z) and the slopes
// dz/dq, d2z/dq2; q <= 0 is lift-off (all zero). docs/performance.md says why it exists.
//
// The same safeguarded Halley iteration as `_halley_root` in exact.py, lane by lane:
// one update for every lane in a vectorisable loop (the common case: from the step's
// predicted warm start one update is at machine precision), then the full loop (bracket,
// bisection fallback, convergence test, at most MAX_ITERS updates) for any lane that did
// not converge. XLA's CPU backend cannot do this itself: it cuts the update into many
// small loops (it never duplicates an exp, log or divide into two consumers) and its
// float64 log is a scalar libm call per element.
//
// Determinism: compiled without fast-math, with exp and log written here in plain
// arithmetic, and with every lane's first update in the same full-width vector loop
// (`solve`), a root does not depend on how the batch is split (sharded and unsharded
// runs stay bit-identical).
//
// Vectorisation: gcc must if-convert the whole update to vectorise the lane loop, and it
// gives up on any conditional operation it counts as possibly trapping (an int -> float
// conversion, hence the bit tricks for k in log_pos) or on small changes of form (`&` for
// `&&` in `update`, an `&&` in the lane loop). It then runs the loop scalar, several times
// slower, with no error: check a changed kernel with `objdump -d` (about 850 zmm
// instructions in each float64 `solve`, 750 in each float32 one).

#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>
#include <type_traits>

#include "xla/ffi/api/ffi.h"

namespace ffi = xla::ffi;

namespace {

constexpr int kMaxIters = 60;  // as exact.py: the bisection fallback halves the bracket

// The bits of a float as the integer of its width, and back (C++20's std::bit_cast).
template <typename To, typename From>
inline To bit_cast(From x) {
  static_assert(sizeof(To) == sizeof(From), "bit_cast needs types of one size");
  To y;
  std::memcpy(&y, &x, sizeof y);
  return y;
}

// fdlibm's __ieee754_log (error < 1 ulp) for positive normal x, without branches.
inline double log_pos(double x) {
  constexpr double ln2_hi = 6.93147180369123816490e-01, ln2_lo = 1.90821492927058770002e-10;
  constexpr double Lg1 = 6.666666666666735130e-01, Lg2 = 3.999999999940941908e-01,
                   Lg3 = 2.857142874366239149e-01, Lg4 = 2.222219843214978396e-01,
                   Lg5 = 1.818357216161805012e-01, Lg6 = 1.531383769920937332e-01,
                   Lg7 = 1.479819860511658591e-01;
  const int64_t b = bit_cast<int64_t>(x);
  const int64_t hx = b >> 32;
  const int64_t frac = hx & 0x000fffff;
  const int64_t i = (frac + 0x95f64) & 0x100000;  // mantissa >= sqrt(2): halve it
  const int64_t k = ((hx >> 20) - 1023) + (i >> 20);
  const int64_t mb = ((frac | (i ^ 0x3ff00000)) << 32) | (b & 0xffffffffLL);
  const double f = bit_cast<double>(mb) - 1.0;  // in [sqrt(2)/2 - 1, sqrt(2) - 1)
  // k as a double without an int64 -> double conversion (not a vector op before AVX-512)
  const double dk =
      bit_cast<double>(static_cast<int64_t>(k + 0x4338000000000000LL)) - 6755399441055744.0;
  const double s = f / (2.0 + f);
  const double z = s * s, w = z * z;
  const double t1 = w * (Lg2 + w * (Lg4 + w * Lg6));
  const double t2 = z * (Lg1 + w * (Lg3 + w * (Lg5 + w * Lg7)));
  const double R = t2 + t1;
  const double hfsq = 0.5 * f * f;
  return dk * ln2_hi - ((hfsq - (s * (hfsq + R) + dk * ln2_lo)) - f);
}

// fdlibm's __ieee754_logf, the same steps in single precision.
inline float log_pos(float x) {
  constexpr float ln2_hi = 6.9313812256e-01f, ln2_lo = 9.0580006145e-06f;
  constexpr float Lg1 = 6.6666668653e-01f, Lg2 = 4.0000000596e-01f, Lg3 = 2.8571429849e-01f,
                  Lg4 = 2.2222198546e-01f, Lg5 = 1.8183572590e-01f, Lg6 = 1.5313838422e-01f,
                  Lg7 = 1.4798198640e-01f;
  const int32_t ix = bit_cast<int32_t>(x);
  const int32_t frac = ix & 0x007fffff;
  const int32_t i = (frac + (0x95f64 << 3)) & 0x800000;  // mantissa >= sqrt(2): halve it
  const int32_t k = ((ix >> 23) - 127) + (i >> 23);
  const float f = bit_cast<float>(frac | (i ^ 0x3f800000)) - 1.0f;
  // k as a float without an int -> float conversion (which, trapping, blocks if-conversion)
  const float dk = bit_cast<float>(static_cast<int32_t>(k + 0x4b400000)) - 12582912.0f;
  const float s = f / (2.0f + f);
  const float z = s * s, w = z * z;
  const float t1 = w * (Lg2 + w * (Lg4 + w * Lg6));
  const float t2 = z * (Lg1 + w * (Lg3 + w * (Lg5 + w * Lg7)));
  const float R = t2 + t1;
  const float hfsq = 0.5f * f * f;
  return dk * ln2_hi - ((hfsq - (s * (hfsq + R) + dk * ln2_lo)) - f);
}

// exp after fdlibm's argument reduction (error about 1 ulp), without branches; x is clamped to
// [-746, 709.78] (results 0 to DBL_MAX; NaN stays NaN through the arithmetic).
inline double exp_clamped(double x) {
  constexpr double ln2_hi = 6.93147180369123816490e-01, ln2_lo = 1.90821492927058770002e-10;
  constexpr double inv_ln2 = 1.44269504088896338700e+00;
  constexpr double shifter = 6755399441055744.0;  // 1.5 * 2^52: rounds to an integer
  x = x < -746.0 ? -746.0 : x;
  x = x > 709.78 ? 709.78 : x;
  const double kd = (x * inv_ln2 + shifter) - shifter;  // round to nearest
  const int64_t k = bit_cast<int64_t>(kd + shifter) - bit_cast<int64_t>(shifter);
  const double hi = x - kd * ln2_hi, lo = kd * ln2_lo;
  const double r = hi - lo;
  // exp(r) = 1 + r + r^2 p(r), p the Taylor series to degree 13 (|r| <= ln2/2: the
  // remainder is below 1e-17); no division, unlike fdlibm's rational form.
  double p = 1.0 / 6227020800.0;
  p = p * r + 1.0 / 479001600.0;
  p = p * r + 1.0 / 39916800.0;
  p = p * r + 1.0 / 3628800.0;
  p = p * r + 1.0 / 362880.0;
  p = p * r + 1.0 / 40320.0;
  p = p * r + 1.0 / 5040.0;
  p = p * r + 1.0 / 720.0;
  p = p * r + 1.0 / 120.0;
  p = p * r + 1.0 / 24.0;
  p = p * r + 1.0 / 6.0;
  p = p * r + 0.5;
  const double y = 1.0 + (hi - (lo - r * r * p));
  // 2^k in two factors: k reaches -1075 (subnormal results), below one double's exponent
  const int64_t k1 = k >> 1, k2 = k - k1;
  return y * bit_cast<double>((k1 + 1023) << 52) * bit_cast<double>((k2 + 1023) << 52);
}

// The same in single precision: x clamped to [-104, 88.72], the Taylor series to degree 7
// (remainder below 6e-9 of the result, a tenth of float's eps).
inline float exp_clamped(float x) {
  constexpr float ln2_hi = 6.9314575195e-01f, ln2_lo = 1.4286067653e-06f;
  constexpr float inv_ln2 = 1.4426950216e+00f;
  constexpr float shifter = 12582912.0f;  // 1.5 * 2^23: rounds to an integer
  x = x < -104.0f ? -104.0f : x;
  x = x > 88.72f ? 88.72f : x;
  const float kd = (x * inv_ln2 + shifter) - shifter;
  const int32_t k = bit_cast<int32_t>(kd + shifter) - bit_cast<int32_t>(shifter);
  const float hi = x - kd * ln2_hi, lo = kd * ln2_lo;
  const float r = hi - lo;
  float p = 1.0f / 5040.0f;
  p = p * r + 1.0f / 720.0f;
  p = p * r + 1.0f / 120.0f;
  p = p * r + 1.0f / 24.0f;
  p = p * r + 1.0f / 6.0f;
  p = p * r + 0.5f;
  const float y = 1.0f + (hi - (lo - r * r * p));
  const int32_t k1 = k >> 1, k2 = k - k1;  // k reaches -150
  return y * bit_cast<float>((k1 + 127) << 23) * bit_cast<float>((k2 + 127) << 23);
}

// The iteration in the lanes' own precision F (double for float64, float for float32), as
// exact.py's `_halley_root` runs it in the dtype of its inputs.
template <typename F>
struct Iterate {
  F z, lo, hi, err, dzdq, d2zdq2;
};

// One safeguarded Halley update of a lane (exact.py's `update`, same operations).
template <typename F>
inline Iterate<F> update(const Iterate<F>& c, F q, F k_t, F C, F m, F tol, F tiny) {
  const F one = 1, half = 0.5, two = 2, three = 3, quarter = 0.25;
  const bool active = !(c.err <= tol);  // NaN counts as not converged
  const F zs = c.z > tiny ? c.z : tiny;
  const F Czm = C * exp_clamped(m * log_pos(zs));
  const F r = Czm + k_t * (c.z - q);
  // Two reciprocals instead of six divisions (a division costs several multiplies here);
  // the rounding differs from exact.py's by an ulp or so, the iteration is the same.
  const F inv_z = one / zs;
  const F t = m * Czm * inv_z;
  const F r1 = t + k_t;
  const F inv_r1 = one / r1;
  const F a2 = (half * (m - one)) * (t * inv_r1) * inv_z;
  const F a3 = ((m - two) / three) * a2 * inv_z;
  const F lo = r < 0 ? c.z : c.lo;
  const F hi = r >= 0 ? c.z : c.hi;
  const F newton = -r * inv_r1;
  const F d = one + a2 * newton;
  const bool halley = (d > half) && (d < two);
  const F dz = halley ? newton / d : newton;
  F z_new = c.z + dz;
  const bool inside = (z_new >= lo) && (z_new <= hi);
  z_new = inside ? z_new : half * (lo + hi);
  const F adz = std::fabs(dz);
  F err_new = (halley ? (a2 * a2 + std::fabs(a3)) * adz : std::fabs(a2)) * adz * adz;
  if (adz > quarter * zs) err_new = (err_new != err_new || err_new >= adz) ? err_new : adz;
  err_new = inside ? err_new : hi - lo;
  const F dzdq = k_t * inv_r1;
  Iterate<F> out;
  out.z = active ? z_new : c.z;
  out.lo = lo;
  out.hi = hi;
  out.err = active ? err_new : F(0);
  out.dzdq = dzdq;
  out.d2zdq2 = -two * a2 * dzdq * dzdq;
  return out;
}

template <typename F>
inline Iterate<F> start(F q, F guess) {
  Iterate<F> c;
  c.z = (guess > 0 && guess < q) ? guess : q;  // exact.py: clip, then from the right
  c.lo = 0;
  c.hi = q;
  c.err = std::numeric_limits<F>::infinity();
  c.dzdq = 1;
  c.d2zdq2 = 0;
  return c;
}

struct Lanes {  // the kernel's operands (native/__init__.py): one value per lane ...
  size_t n;
  const void *q, *z0, *q0, *s1, *s2;  // compression and the warm start's predictor
  const void *k_t, *C, *m;  // ... except these, one value for all when kScalarParams
  void *W, *z, *dzdq, *d2zdq2;
};

// One lane from its raw inputs: the predictor's warm start, lift-off (q <= 0 solves a stand-in
// problem, q = 1, and returns zeros), the first update and the outputs. `again`: the first
// update of a q > 0 lane did not pass the convergence test (the caller then runs `straggler`).
template <typename F>
struct LaneOut {
  F W, z, dzdq, d2zdq2;
  bool again;
};

template <typename F>
inline LaneOut<F> outputs(F q, F kt, const Iterate<F>& c) {
  const bool pos = q > 0;
  LaneOut<F> o;
  o.z = pos ? c.z : F(0);
  o.W = pos ? kt * (q - c.z) : F(0);
  o.dzdq = pos ? c.dzdq : F(0);
  o.d2zdq2 = pos ? c.d2zdq2 : F(0);
  o.again = false;
  return o;
}

template <typename F>
inline F stand_in_q(F q) { return q > 0 ? q : F(1); }

template <typename F>
inline F warm_start(F q, F z0, F q0, F s1, F s2) {
  const F dq = q - q0;  // exact.py's `_predict`
  const F g = z0 + dq * (s1 + F(0.5) * s2 * dq);
  return q > 0 ? g : F(1);
}

template <typename F>
inline LaneOut<F> first_update(F q, F z0, F q0, F s1, F s2, F kt, F C, F m) {
  constexpr F eps = std::numeric_limits<F>::epsilon(), tiny = std::numeric_limits<F>::min();
  const F qs = stand_in_q(q);
  const F tol = F(8) * eps * qs;
  const Iterate<F> c = update(start(qs, warm_start(q, z0, q0, s1, s2)), qs, kt, C, m, tol, tiny);
  LaneOut<F> o = outputs(q, kt, c);
  // a lift-off lane's stand-in needs no more (`&`, not `&&`: a branch would stop the vectoriser)
  o.again = (q > 0) & !(c.err <= tol);
  return o;
}

// The whole iteration for one lane (bracket, bisection fallback, convergence test), from the
// same start as `first_update`.
template <typename F>
inline LaneOut<F> straggler(F q, F z0, F q0, F s1, F s2, F kt, F C, F m) {
  constexpr F eps = std::numeric_limits<F>::epsilon(), tiny = std::numeric_limits<F>::min();
  const F qs = stand_in_q(q);
  const F tol = F(8) * eps * qs;
  Iterate<F> c = update(start(qs, warm_start(q, z0, q0, s1, s2)), qs, kt, C, m, tol, tiny);
  for (int it = 1; it < kMaxIters && !(c.err <= tol); ++it) c = update(c, qs, kt, C, m, tol, tiny);
  return outputs(q, kt, c);
}

template <typename T, bool kScalarParams>
void solve(const Lanes& a) {
  const T *q = static_cast<const T*>(a.q), *z0 = static_cast<const T*>(a.z0),
          *q0 = static_cast<const T*>(a.q0), *s1 = static_cast<const T*>(a.s1),
          *s2 = static_cast<const T*>(a.s2), *k_t = static_cast<const T*>(a.k_t),
          *C = static_cast<const T*>(a.C), *m = static_cast<const T*>(a.m);
  T *W = static_cast<T*>(a.W), *z = static_cast<T*>(a.z), *dzdq = static_cast<T*>(a.dzdq),
    *d2zdq2 = static_cast<T*>(a.d2zdq2);
  // Lanes go through the vectorised first update in blocks of exactly kBlock (the last block
  // padded with lift-off lanes): every lane then runs the very same instructions wherever it
  // sits in the batch, so a result does not depend on the batch's size or split, even where
  // the compiler fuses multiply-adds. All arithmetic is in that one loop, the rare straggler
  // gets its own pass. A full block is read and written in place; only the last, partial
  // block is staged (copied into padded local arrays and its outputs back), because copies
  // of a run-time length become library memmove calls, which cost more than the block's
  // arithmetic in profiles.
  constexpr size_t kBlock = 64;
  constexpr size_t kIn = 8;  // q, z0, q0, s1, s2, k_t, C, m
  alignas(64) T stage_in[kIn][kBlock];
  alignas(64) T stage_out[4][kBlock];
  // The lane flags' width sets how many lanes the vectoriser takes per iteration (the
  // narrowest type in the loop decides): 32 doubles or 64 floats, 4 AVX-512 vectors, whose
  // independent chains hide the update's latency. Bytes for doubles (64 lanes, 8 vectors)
  // spill registers; one vector per iteration waits on its own chain (both slower).
  using Flag = std::conditional_t<sizeof(T) == 8, int16_t, int8_t>;
  Flag again[kBlock];
  if (a.n == 0) return;  // nothing to solve (and k_t[0] may not exist)
  const T k0 = k_t[0], C0 = C[0], m0 = m[0];
  const T* src[kIn] = {q, z0, q0, s1, s2, k_t, C, m};
  T* dst[4] = {W, z, dzdq, d2zdq2};
  const size_t n_in = kScalarParams ? 5 : kIn;
  for (size_t b0 = 0; b0 < a.n; b0 += kBlock) {
    const size_t nb = a.n - b0 < kBlock ? a.n - b0 : kBlock;
    const bool staged = nb < kBlock;
    const T* in[kIn];
    T* out[4];
    for (size_t v = 0; v < kIn; ++v) in[v] = v < n_in ? src[v] + b0 : src[v];
    for (size_t v = 0; v < 4; ++v) out[v] = staged ? stage_out[v] : dst[v] + b0;
    if (staged) {
      for (size_t v = 0; v < n_in; ++v) {
        for (size_t j = 0; j < nb; ++j) stage_in[v][j] = src[v][b0 + j];
        // padding: q = 0 (a lift-off lane), with well-posed parameters (1) for its stand-in
        for (size_t j = nb; j < kBlock; ++j) stage_in[v][j] = v < 5 ? T(0) : T(1);
        in[v] = stage_in[v];
      }
    }
    const auto put = [&out](size_t j, const LaneOut<T>& o) {
      out[0][j] = o.W;
      out[1][j] = o.z;
      out[2][j] = o.dzdq;
      out[3][j] = o.d2zdq2;
    };
    const T *iq = in[0], *iz0 = in[1], *iq0 = in[2], *is1 = in[3], *is2 = in[4],
            *ikt = in[5], *iC = in[6], *im = in[7];
    // Every lane: one update, in a loop the compiler vectorises.
    Flag any = 0;
#pragma omp simd reduction(| : any)
    for (size_t j = 0; j < kBlock; ++j) {
      const T kt = kScalarParams ? k0 : ikt[j], Ci = kScalarParams ? C0 : iC[j],
              mi = kScalarParams ? m0 : im[j];
      const LaneOut<T> o = first_update(iq[j], iz0[j], iq0[j], is1[j], is2[j], kt, Ci, mi);
      put(j, o);
      again[j] = o.again;
      any |= o.again;
    }
    if (any) {
      for (size_t j = 0; j < nb; ++j) {
        if (!again[j]) continue;
        const T kt = kScalarParams ? k0 : ikt[j], Ci = kScalarParams ? C0 : iC[j],
                mi = kScalarParams ? m0 : im[j];
        put(j, straggler(iq[j], iz0[j], iq0[j], is1[j], is2[j], kt, Ci, mi));
      }
    }
    if (staged)
      for (size_t v = 0; v < 4; ++v)
        for (size_t j = 0; j < nb; ++j) dst[v][b0 + j] = stage_out[v][j];
  }
}

template <ffi::DataType DT>
ffi::Error SoftContactImpl(ffi::Buffer<DT> q, ffi::Buffer<DT> k_t, ffi::Buffer<DT> C,
                           ffi::Buffer<DT> m, ffi::Buffer<DT> z0, ffi::Buffer<DT> q0,
                           ffi::Buffer<DT> s1, ffi::Buffer<DT> s2, ffi::ResultBuffer<DT> W,
                           ffi::ResultBuffer<DT> z, ffi::ResultBuffer<DT> dzdq,
                           ffi::ResultBuffer<DT> d2zdq2) {
  using T = ffi::NativeType<DT>;
  const size_t n = q.element_count();
  const size_t np = k_t.element_count();
  // k_t, C and m: one value for every lane, or one per lane (native/__init__.py sees to it)
  if (z0.element_count() != n || q0.element_count() != n || s1.element_count() != n ||
      s2.element_count() != n || C.element_count() != np || m.element_count() != np ||
      (np != 1 && np != n))
    return ffi::Error(ffi::ErrorCode::kInvalidArgument,
                      "jaxsus soft_contact kernel: k_t, C and m must all have one element or "
                      "q's count, and the predictor q's count");
  const Lanes a{n, q.typed_data(), z0.typed_data(), q0.typed_data(), s1.typed_data(),
                s2.typed_data(), k_t.typed_data(), C.typed_data(), m.typed_data(),
                W->typed_data(), z->typed_data(), dzdq->typed_data(), d2zdq2->typed_data()};
  if (np == 1 && n != 1)
    solve<T, true>(a);
  else
    solve<T, false>(a);
  return ffi::Error::Success();
}

}  // namespace

#define JAXSUS_BIND(DT)                       \
  ffi::Ffi::Bind()                            \
      .Arg<ffi::Buffer<DT>>()   /* q */       \
      .Arg<ffi::Buffer<DT>>()   /* k_t */     \
      .Arg<ffi::Buffer<DT>>()   /* C */       \
      .Arg<ffi::Buffer<DT>>()   /* m */       \
      .Arg<ffi::Buffer<DT>>()   /* z0 */      \
      .Arg<ffi::Buffer<DT>>()   /* q0 */      \
      .Arg<ffi::Buffer<DT>>()   /* dz/dq */   \
      .Arg<ffi::Buffer<DT>>()   /* d2z/dq2 */ \
      .Ret<ffi::Buffer<DT>>()   /* W */       \
      .Ret<ffi::Buffer<DT>>()   /* z */       \
      .Ret<ffi::Buffer<DT>>()   /* dz/dq */   \
      .Ret<ffi::Buffer<DT>>()   /* d2z/dq2 */

XLA_FFI_DEFINE_HANDLER_SYMBOL(JaxsusSoftContactF64, SoftContactImpl<ffi::DataType::F64>,
                              JAXSUS_BIND(ffi::DataType::F64));
XLA_FFI_DEFINE_HANDLER_SYMBOL(JaxsusSoftContactF32, SoftContactImpl<ffi::DataType::F32>,
                              JAXSUS_BIND(ffi::DataType::F32));
