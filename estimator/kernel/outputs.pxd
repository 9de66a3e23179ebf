cimport cython
from dbc.layout cimport MessageLayout, SignalLayout, encode
from estimator.kernel.diagnostics cimport ClutchDiagnostics
from estimator.kernel.bounds cimport EstimateBounds
from estimator.kernel.adaptation cimport ParameterEstimates

cdef class OurMessage:
    cdef public MessageLayout layout
    cdef public str name
    cdef public long frame_id
    cdef public bint extended
    cdef public int counter
    cdef public dict by_name
    cdef unsigned char buf[64]
    @cython.locals(c=int)
    cpdef int encode_next(self)
    @cython.locals(n=int)
    cpdef bytes frame(self)

cdef class OutputFrames:
    cdef public OurMessage clutch, output, status, plaus
    cdef public SignalLayout p_mask, p_na, p_rate, p_incons, p_frozen
    cdef public SignalLayout c_valid, c_step, c_T_c, c_T_c1, c_T_c2, o_valid, o_step, o_T_o, o_T_L
    cdef public SignalLayout s_state, s_variant, s_mask, s_e2e, s_dbc, s_cal
    cdef public SignalLayout s_drop, c_split, o_load
    cdef public OurMessage bounds, diag, params, friction
    cdef public SignalLayout p_m_ok, p_g_ok, p_k_ok, p_e_ok, p_w_ok, p_mass, p_grade, p_kappa, p_gain, p_bias, p_wheel
    cdef public SignalLayout p_b_ok, f_ok1, f_ok2, f_c1, f_c2, f_s1, f_s2
    cdef public SignalLayout b_step, b_T_c, b_T_c1, b_T_c2, b_T_o, b_T_L
    cdef public SignalLayout d_e_ok, d_th_ok, d_count, d_E1, d_E2, d_th1, d_th2
    cdef public list frames
    cdef public bytearray records
    cdef public Py_ssize_t rec_len
    cdef public long long n_tx, n_records
    cpdef void estimate(self, long long t_us, int valid_c, int valid_o, int step, double T_c, double T_c1,
                        double T_c2, double T_o, double T_L, int split_valid=*, int load_valid=*)
    cpdef void status_frame(self, long long t_us, int state, int variant, int mask, long long e2e,
                            int dbc_hash, int cal_hash, long long rx_dropped)
    cpdef void bounds_frame(self, long long t_us, int step, EstimateBounds b)
    cpdef void diag_frame(self, long long t_us, ClutchDiagnostics d)
    cpdef void plausibility_frame(self, long long t_us, int mask, long long na, long long rate, long long incons,
                                  long long frozen)
    cpdef void param_frame(self, long long t_us, ParameterEstimates p)
    @cython.locals(c=int)
    cdef void _emit(self, OurMessage m, long long t_us)
    @cython.locals(n=int, o=cython.Py_ssize_t, r=cython.p_uchar, k=int, fid=cython.longlong, head=int)
    cdef void _record(self, OurMessage m, long long t_us)
    @cython.locals(r=cython.p_uchar, o=cython.Py_ssize_t, u=cython.ulonglong, k=int, aid=int, n=int, head=int)
    cpdef list take(self)
    @cython.locals(n=cython.longlong)
    cpdef tuple take_records(self)
