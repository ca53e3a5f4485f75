/*
 * test.h -- the unit tests' whole framework: checks that count, and a
 * summary line ("name: N passed, N failed") that tests/run.sh adds up.
 *
 * Usage: TEST(name) { CHECK(x); CHECK_NEAR(a, b, eps); }  ... then in main:
 * RUN(name); ... return test_summary("test_foo");
 */
#ifndef TEST_H
#define TEST_H

#include <math.h>
#include <stdio.h>
#include <string.h>

static int test_passed, test_failed, test_cur_failed;

#define TEST(name) static void name(void)

#define CHECK(cond) do { \
        if (!(cond)) { \
            fprintf(stderr, "%s:%d: check failed: %s\n", __FILE__, __LINE__, #cond); \
            test_cur_failed++; \
        } \
    } while (0)

#define CHECK_NEAR(a, b, eps) do { \
        double a_ = (a), b_ = (b); \
        if (!(fabs(a_ - b_) <= (eps))) { \
            fprintf(stderr, "%s:%d: %s = %.9g, expected %s = %.9g (within %g)\n", \
                    __FILE__, __LINE__, #a, a_, #b, b_, (double)(eps)); \
            test_cur_failed++; \
        } \
    } while (0)

#define CHECK_STR_CONTAINS(hay, needle) do { \
        const char *h_ = (hay), *n_ = (needle); \
        if (!h_ || !strstr(h_, n_)) { \
            fprintf(stderr, "%s:%d: \"%s\" does not contain \"%s\"\n", \
                    __FILE__, __LINE__, h_ ? h_ : "(null)", n_); \
            test_cur_failed++; \
        } \
    } while (0)

#define RUN(name) do { \
        test_cur_failed = 0; \
        name(); \
        if (test_cur_failed) { test_failed++; fprintf(stderr, "FAIL %s\n", #name); } \
        else test_passed++; \
    } while (0)

static inline int test_summary(const char *suite)
{
    printf("%s: %d passed, %d failed\n", suite, test_passed, test_failed);
    return test_failed ? 1 : 0;
}

#endif
