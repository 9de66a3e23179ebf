cdef class RoadLoad:
    cdef public double r_w, m_v, F_rr, c_aero
    cpdef double at(self, double v, double g_sin=*)
