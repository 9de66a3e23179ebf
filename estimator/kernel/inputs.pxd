# Types of estimator/kernel/inputs.py for the Cython build (declarations only).
cimport cython
from dbc.layout cimport MessageLayout, SignalLayout, round_half_even
from estimator.kernel.checks cimport MessageCheck
from estimator.kernel.plausibility cimport Plausibility
from estimator.kernel._contract cimport *

cdef class MapEntry:
    cdef public SignalLayout signal
    cdef public int meas
    cdef public double factor, offset
    cdef public bint is_int
    cdef public tuple invalid
    cdef public object remap

cdef class InputMessage:
    cdef public MessageCheck check
    cdef public str name
    cdef public long frame_id
    cdef public bint extended, was_timed_out
    cdef public list entries
    cdef public int bit

cdef class InputStage:
    cdef public object smap
    cdef public bint no_e2e
    cdef public list messages, timeout_order
    cdef public dict by_id, extended, bits
    cdef public object input_ids
    cdef public int required_mask, n_samples, n_invalid, last_kind
    cdef public long long frames
    cdef public str last_error
    cdef public Plausibility plaus
    cdef int sample_meas[MAX_SAMPLES]
    cdef double sample_val[MAX_SAMPLES]
    cdef bint sample_ok[MAX_SAMPLES]
    cdef int invalid_meas[MAX_SAMPLES]
    cdef int pend[MAX_SAMPLES]

    @cython.locals(chk=MessageCheck, kind=int, bad=int, k=int, e=MapEntry, s=SignalLayout, v=double,
                   iv=object, x=double, plaus=Plausibility, n_pend=int, nx=int, j=int)
    cdef int take(self, InputMessage m, const unsigned char* data, int n, double t)
    cpdef void not_data(self, InputMessage m, int kind)
    @cython.locals(mask=int, m=InputMessage, e=MapEntry)
    cpdef int implausible_mask(self)
    @cython.locals(mask=int, k=int, m=InputMessage, e=MapEntry, timed=bint)
    cpdef int poll_timeouts(self, double now)
    @cython.locals(n=cython.longlong, m=InputMessage)
    cpdef long long e2e_total(self)
