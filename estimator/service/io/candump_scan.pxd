cimport cython
from dbc.layout cimport round_half_even
from estimator.kernel._contract cimport *
from estimator.kernel.pipeline cimport Pipeline

cdef long CAN_ERR_FLAG, CAN_ERR_MASK
cdef long long TWO_53
cdef bytes _HEX_DIGITS, _HEX_VALUE

cpdef int _hex(int c)
@cython.locals(n=cython.longlong, s=int, num=cython.longlong, q=cython.longlong, r=cython.longlong,
               k=cython.longlong, e=int, x=cython.longlong)
cpdef double ns_to_seconds(long long sec, long long fns)

cdef class CandumpScan:
    cdef public object slow, want, first_channel
    cdef public long long lines, frames, other_channel, run_count
    cdef public dict channels
    cdef public bytes run_channel
    cdef unsigned char data[8]
    cpdef void flush_channels(self)
    @cython.locals(i=cython.Py_ssize_t, j=cython.Py_ssize_t, nxt=cython.Py_ssize_t, b=cython.p_const_uchar, slow=bint)
    cpdef void scan(self, Pipeline pipe, bytes buf, Py_ssize_t start, Py_ssize_t end)
    @cython.locals(k=cython.Py_ssize_t)
    cdef Py_ssize_t _next_newline(self, const unsigned char* buf, Py_ssize_t j, Py_ssize_t end)
    @cython.locals(p=cython.Py_ssize_t, sec=cython.longlong, nd=int, fns=cython.longlong, nf=int,
                   c0=cython.Py_ssize_t, c1=cython.Py_ssize_t, h0=cython.Py_ssize_t, arb=cython.longlong,
                   d=int, nh=int, ext=bint, n=int, hi=int, lo=int, ts=double,
                   hv=cython.p_const_uchar)
    cdef Py_ssize_t _fast(self, Pipeline pipe, const unsigned char* buf, Py_ssize_t i, Py_ssize_t end)

@cython.locals(k=cython.Py_ssize_t, nm=cython.p_const_uchar)
cdef bint _same(const unsigned char* buf, Py_ssize_t a, Py_ssize_t b, bytes name)

cdef class _Stamps:
    cdef long long last_sec
    cdef Py_ssize_t ns
    cdef unsigned char dg[24]

@cython.locals(hx=cython.p_const_uchar, t=cython.longlong, neg=bint, sec=cython.longlong, frac=cython.longlong,
               ns=cython.Py_ssize_t, k=cython.Py_ssize_t, a=cython.longlong, nd=cython.Py_ssize_t, b=int)
cdef Py_ssize_t _put_line(unsigned char* o, Py_ssize_t p, _Stamps st, long long t_us, long long aid, bint ext,
                          const unsigned char* d, Py_ssize_t d0, Py_ssize_t n, const unsigned char* cp,
                          Py_ssize_t nch) noexcept

@cython.locals(ch=bytes, nch=cython.Py_ssize_t, out=bytearray, o=cython.p_uchar, st=_Stamps, p=cython.Py_ssize_t,
               n=cython.Py_ssize_t, data=bytes, t_us=cython.longlong, aid=cython.longlong, ext=bint)
cpdef str format_frames(list frames, str channel)

@cython.locals(ch=bytes, nch=cython.Py_ssize_t, head=int, out=bytearray, o=cython.p_uchar, r=cython.p_const_uchar,
               st=_Stamps, p=cython.Py_ssize_t, q=cython.Py_ssize_t, u=cython.ulonglong, k=int, aid=cython.longlong,
               n=cython.Py_ssize_t)
cpdef str format_records(bytearray records, Py_ssize_t count, str channel)
