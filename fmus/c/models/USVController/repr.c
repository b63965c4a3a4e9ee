/* Python's float repr: the fewest significant digits that read back as x, in fixed notation
 * for decimal exponents -4 .. 15 and in exponent notation otherwise. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "repr.h"

const char *usvc_repr(double x, char out[32]) {
    if (!isfinite(x)) {
        snprintf(out, 32, "%s", isnan(x) ? "nan" : x > 0 ? "inf" : "-inf");
        return out;
    }
    int digits = 1;
    for (; digits < 17; digits++) {
        snprintf(out, 32, "%.*e", digits - 1, x);
        if (strtod(out, NULL) == x) break;
    }
    snprintf(out, 32, "%.*e", digits - 1, x);
    int exponent = atoi(strchr(out, 'e') + 1);
    if (exponent >= -4 && exponent < 16) {
        int decimals = digits - 1 - exponent;
        snprintf(out, 32, "%.*f", decimals > 0 ? decimals : 0, x);
        if (!strchr(out, '.')) strcat(out, ".0");
    }
    return out;
}
