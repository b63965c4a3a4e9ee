/* Numbers in messages as Python prints them. */
#ifndef USVC_REPR_H
#define USVC_REPR_H

/* The shortest decimal form of x that reads back as x (Python's repr of a float), in out. */
const char *usvc_repr(double x, char out[32]);

#endif
