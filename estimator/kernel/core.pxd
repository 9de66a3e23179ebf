cimport cython
from libc.math cimport floor, ceil
from estimator.kernel._contract cimport *
from estimator.kernel.observers.base cimport Measurements, Observer

cdef double INF

cdef class EstimatorCore:
    cdef public object cal
    cdef public str variant
    cdef public double dt, timeout, settle_time, hold_time
    cdef public Observer observer
    cdef public tuple required
    cdef int req[N_MEAS]
    cdef int n_required
    cdef public long long samples, late, nonfinite, dropped, n_resets
    cdef double q_t[QUEUE_CAPACITY]
    cdef int q_i[QUEUE_CAPACITY]
    cdef double q_v[QUEUE_CAPACITY]
    cdef public Measurements meas
    cdef public int q_pos, q_len
    cdef public double t_last, t_done, t0, settle_start, stale_since, tf, last_t
    cdef public bint anchored, fresh_state, holding, tf_known, last_valid, last_valid_c, last_valid_o, last_valid_s, last_valid_l
    cdef public long long k, last_k
    cdef public double T_c, T_c1, T_c2, T_o, T_L, omega_t_hat, omega_o_hat, omega_w_hat
    cdef public object bus
    cdef public bint has_T_c, has_T_c12, has_T_o, valid_T_c, valid_T_c12, valid_T_o, valid_T_L

    @cython.locals(i=int)
    cpdef void reset(self)
    @cython.locals(j=int)
    cpdef void put(self, int i, double t, double value)
    @cython.locals(k=cython.longlong, n=int, j=int)
    cdef void _make_room(self)
    cpdef void invalidate(self, int i)
    @cython.locals(valid=cython.p_bint, stamp=cython.p_double, req=cython.p_int, lo=double, ts=double, i=int, j=int)
    cdef double _fresh_until(self)
    @cython.locals(t0=double, dt=double, k=cython.longlong)
    cdef long long _k_last_at_or_before(self, double x)
    @cython.locals(t0=double, dt=double, k=cython.longlong)
    cdef long long _k_first_at_or_after(self, double x)
    cpdef long long advance_to(self, double now)
    @cython.locals(t0=double, dt=double, obs=Observer, meas=Measurements, k_first=cython.longlong,
                   k_now=cython.longlong, k=cython.longlong, t_k=double, pos=int, i=int, n=cython.longlong,
                   n_s=cython.longlong, n_f=cython.longlong, t_fresh=double, j=cython.longlong, ts=double,
                   q_t=cython.p_double, q_i=cython.p_int, q_v=cython.p_double, q_len=int, m_value=cython.p_double,
                   m_stamp=cython.p_double, m_valid=cython.p_bint, m_new=cython.p_int,
                   m_is_new=cython.p_bint, n_new=int)
    cdef long long _run(self, double now, list record) except? -1
    @cython.locals(meas=Measurements)
    cdef void _one(self, long long k, double t_k, bint fresh, list record)
    @cython.locals(o=Observer, base=bint, v_c=bint, v_s=bint, v_o=bint, v_l=bint, has_c=bint, has_c12=bint,
                   has_o=bint)
    cdef void _keep(self, long long k, double t_k, bint fresh) noexcept
    cdef void _keep_invalid(self, long long k, double t_k) noexcept
