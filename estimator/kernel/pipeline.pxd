cimport cython
from libc.math cimport isfinite
from dbc.layout cimport round_half_even
from estimator.kernel._contract cimport *
from estimator.kernel.core cimport EstimatorCore
from estimator.kernel.inputs cimport InputMessage, InputStage
from estimator.kernel.plausibility cimport Plausibility
from estimator.kernel.outputs cimport OutputFrames
from estimator.kernel.diagnostics cimport ClutchDiagnostics
from estimator.kernel.bounds cimport EstimateBounds
from estimator.kernel.adaptation cimport ParameterEstimates

cdef class Pipeline:
    cdef public object config, calibration, codec, out_codec, held, tap_ids, _timer, bus
    cdef public double frame_t
    cdef public bint has_frame
    cdef public str variant
    cdef public int param_every
    cdef public long param_id, fric_id
    cdef public ParameterEstimates params
    cdef public int variant_code, status_every, dbc_hash, cal_hash, state, timeout_mask, required_mask
    cdef public InputStage inputs
    cdef public dict tx_ids
    cdef public long clutch_id, output_id, status_id, bounds_id, diag_id, plaus_id, own_lo, own_hi
    cdef public ClutchDiagnostics diag
    cdef public EstimateBounds bounds
    cdef public OutputFrames out
    cdef public bint every_input, has_estimate, ever_valid, silent, has_last, has_last_input, has_sent
    cdef public bint has_end, has_base
    cdef public long long period_us, silence_us, horizon_us, step_time_ns, last_us, next_k, last_input_us
    cdef public long long sent_step, e2e_at_status, t_end_us, base_start_us, covered_us, epoch_us
    cdef public bint has_epoch
    cdef public double dt
    cdef public long long n_frames_rx, n_frames_input, n_frames_rejected, n_frames_ignored, n_frames_own
    cdef public long long n_late_frames, n_frames_tx, n_estimates, n_steps, n_resumes, n_resets
    cdef public long long n_time_outliers, n_time_jumps, rx_dropped, n_valid_estimates
    cdef public list tapped
    cdef public EstimatorCore core

    cpdef void reset_observers(self)
    cpdef list on_frame(self, object msg)
    @cython.locals(flags=int, data=bytes)
    cpdef void take_message(self, object msg)
    cdef void take_raw(self, long long t_us, long aid, int flags, const unsigned char* data, int n)
    cpdef void tick_us(self, long long now_us)
    cpdef void finish_raw(self)
    cdef void _note_end(self, long long t_us)
    @cython.locals(h_us=cython.longlong, hd=bytes)
    cdef void _discontinuity(self, long long t_us, long aid, int flags, const unsigned char* data, int n)
    cdef void _restart_time_base(self)
    @cython.locals(had_last=bint, t=double, m=InputMessage, k=int, core=EstimatorCore, inputs=InputStage,
                   j=int)
    cdef void _take(self, long long t_us, long aid, int flags, const unsigned char* data, int n)
    @cython.locals(n=cython.longlong, t0=cython.longlong)
    cdef bint _advance(self, double t)
    @cython.locals(k_last=cython.longlong, k=cython.longlong)
    cdef void _run_grid(self, long long until_us)
    @cython.locals(g_us=cython.longlong, g=double, mask=int, inputs=InputStage, j=int)
    cdef void _tick(self, long long k)
    cdef void _update_state(self)
    cdef bint _valid(self)
    @cython.locals(c=EstimatorCore, T_c=double, T_c1=double, T_c2=double, T_o=double, T_L=double,
                   finite=bint, ok=bint, valid=int, v_c=int, v_s=int, v_o=int)
    cdef void _estimate_frames(self, long long t_us, bint force)
    @cython.locals(e2e=cython.longlong, pl=Plausibility)
    cdef void _status_frame(self, long long t_us)
