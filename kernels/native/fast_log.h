// A table-driven natural log for the CPU, `flog(x)` for normal positive x: x = 2^e m, m in [1, 2),
// log x = e log 2 - log t_i + log1p(m t_i - 1) with t_i = 1 / (1 + i / 2^kLogBits), i = m's top
// kLogBits + 1 bits rounded to kLogBits (|r| = |m t_i - 1| < 2^-10; m = 1 gives r = 0 and log 1 = 0
// exactly, as the i + 1/2 buckets of a plain index would not), log1p by its series to r^4 (truncation
// below r^5 / 5 < 2e-16) evaluated as r + r^2 (a + r^2 b), fewer dependent multiplies than Horner's
// chain. Error below 4e-15 absolute, 1e-13 relative (tests/test_entropy.py), far inside the float64
// tolerance. CUDA keeps wp::log. The soft forward and the backward take every log of a count from
// here, in the native loops and in the Warp-language ones (fast_log), so both stay bit-identical.
//
// flog_inv[i] = 1 / (1 + i / 512) and flog_tab[i] = -log(flog_inv[i]). kLn2Hi is log 2 to
// 43 bits, so e * kLn2Hi is exact for |e| < 1024; kLn2Lo = log 2 - kLn2Hi.
#if defined(__CUDA_ARCH__)
    auto flog = [](double x) { return wp::log(x); };
#else
    constexpr int kLogBits = 9;
    // Computed by the compiler (a constexpr table: no run-time initialisation). inv[i] is the
    // correctly rounded 1 / (1 + i / 512); tab[i] = -log(inv[i]) of that stored double, as
    // 2 atanh(z) with z = (1 - inv) / (1 + inv) <= 1/3, summed in long double to z^63 (the rest is
    // below 1e-30), then rounded once.
    struct FlogTables { double inv[(1 << kLogBits) + 1]; double tab[(1 << kLogBits) + 1]; };
    constexpr auto flog_make = [] {
        FlogTables t{};
        for (int i = 0; i <= (1 << kLogBits); ++i) {
            t.inv[i] = 1.0 / (1.0 + double(i) / double(1 << kLogBits));
            const long double z = (1.0L - t.inv[i]) / (1.0L + t.inv[i]), z2 = z * z;
            long double term = z, sum = 0.0L;
            for (int k = 1; k < 64; k += 2) { sum += term / k; term *= z2; }
            t.tab[i] = double(2.0L * sum);
        }
        return t;
    };
    static constexpr FlogTables flog_tables = flog_make();
    auto flog = [](double x) {
        constexpr double kLn2Hi = 0.6931471805598903;
        constexpr double kLn2Lo = 5.495603971894525e-14;
        unsigned long long b;
        __builtin_memcpy(&b, &x, 8);
        const int e = (int)(b >> 52) - 1023;
        const int i = (int)((((b >> (51 - kLogBits)) & ((1 << (kLogBits + 1)) - 1)) + 1) >> 1);
        b = (b & 0x000fffffffffffffULL) | 0x3ff0000000000000ULL;
        double m;
        __builtin_memcpy(&m, &b, 8);
        const double r = m * flog_tables.inv[i] - 1.0;
        const double r2 = r * r;
        const double p = r + r2 * ((-0.5 + r * 0.3333333333333333) + r2 * -0.25);
        return (double(e) * kLn2Hi + flog_tables.tab[i]) + (p + double(e) * kLn2Lo);
    };
#endif
