# Types of dbc/layout.py for the Cython build (declarations only; the code is layout.py).
cimport cython
from libc.math cimport floor

cdef bytes _CRC
cdef int INIT, XOR_OUT

cdef class SignalLayout:
    cdef public str name
    cdef public int index, length, pos, first_byte, last_byte, frame_length, mux_parent
    cdef public bint big_endian, signed, is_float, present, exact
    cdef public unsigned long long mask, raw
    cdef public double scale, offset, lo, hi, value, inv_lo, inv_hi
    cdef public tuple invalid, mux_ids
    cdef public long long saturations
    @cython.locals(bad=double)
    cpdef bint in_range(self, double v)

cdef class MessageLayout:
    cdef public str name
    cdef public long frame_id
    cdef public bint extended, has_e2e, muxed, fits, any_big
    cdef public int length
    cdef public list signals, payload, decode_order
    cdef public tuple e2e_ids

@cython.locals(raw=cython.ulonglong, j=int, shift=int, b=cython.ulonglong)
cdef unsigned long long get_raw(SignalLayout s, const unsigned char* data)
cdef double physical(SignalLayout s, unsigned long long raw)
@cython.locals(w=cython.ulonglong, j=int)
cdef unsigned long long frame_word(const unsigned char* data, int length, bint big_endian) noexcept
@cython.locals(j=int)
cdef void put_words(unsigned char* buf, int length, unsigned long long le, unsigned long long be) noexcept
@cython.locals(s=SignalLayout, parent=SignalLayout, raw=cython.ulonglong, L=int, words=bint, le=cython.ulonglong,
               be=cython.ulonglong)
cdef void decode(MessageLayout lay, const unsigned char* data)
cpdef void decode_bytes(MessageLayout lay, bytes data)
@cython.locals(r=cython.ulonglong, j=int, shift=int, b=int)
cdef void put_raw(SignalLayout s, unsigned char* buf, unsigned long long raw) noexcept
@cython.locals(r=object, x=double)
cpdef unsigned long long raw_of(SignalLayout s, double v)
@cython.locals(f=double, d=double, r=cython.longlong)
cpdef long long round_half_even(double x)
@cython.locals(s=SignalLayout, v=double, j=int, c=int, L=int, words=bint, le=cython.ulonglong, be=cython.ulonglong,
               r=cython.ulonglong, x=double)
cdef void encode(MessageLayout lay, int counter, unsigned char* buf)
cpdef bytes encode_bytes(MessageLayout lay, int counter)
@cython.locals(crc=int, j=int, b=int, tbl=cython.p_const_uchar)
cdef int profile2_crc(const unsigned char* data, int length, int data_id)
cpdef int profile2_crc_bytes(bytes data, int data_id)
cdef bint e2e_ok(MessageLayout lay, const unsigned char* data)
