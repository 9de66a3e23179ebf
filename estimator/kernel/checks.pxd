# Types of estimator/kernel/checks.py for the Cython build (declarations only).
cimport cython
from dbc.layout cimport MessageLayout, SignalLayout, decode, e2e_ok
from estimator.kernel._contract cimport *

cdef class CounterPart:
    cdef public SignalLayout signal
    cdef public int shift

cdef class MessageCheck:
    cdef public MessageLayout layout
    cdef public str name
    cdef public int length, stuck_after, last_counter, same_count, counter_mode, counter_mod, max_delta, lost
    cdef public long long e2e
    cdef public double timeout, last_t
    cdef public bint has_last, timed_out, check_crc
    cdef public list parts, ranged, bad
    cdef public dict range_by_signal
    cdef long long counts[N_KINDS]

    @cython.locals(kind=int, mode=int, c=int)
    cdef int check(self, double t, const unsigned char* data, int n)
    @cython.locals(bad=int, s=SignalLayout, v=double)
    cdef int range_check(self)
    @cython.locals(c=cython.longlong, p=CounterPart, s=SignalLayout)
    cdef long long _signal_counter(self)
    @cython.locals(last=int, silent=bint, kind=int, delta=int)
    cdef int _alive(self, int c, double t)
    cpdef void not_data(self, int kind)
    cdef int _reject(self, int kind)
    cdef bint _silent_before(self, double t)
    cpdef bint poll_timeout(self, double now)
    cpdef void note_lost(self, int n, bint resync)
    cpdef void restart_time(self)
    cpdef long long count(self, int kind)
