// The `darkhole._darkhole` extension: the library's estimator, controller and loop for Python (numpy at the boundary).

#include "convert.hpp"

PYBIND11_MODULE(_darkhole, m) {
    namespace py = pybind11;
    m.doc() = "darkhole: pair-wise probing and electric field conjugation for coronagraph dark holes (C++ underneath).";
    // darkhole::Error (and FileError) surface as darkhole.Error, a ValueError, with the library's message
    py::register_exception<darkhole::Error>(m, "Error", PyExc_ValueError);
    m.attr("__version__") = DARKHOLE_VERSION;  // the CMake project's version
    darkhole::python::bind_optics(m);
    darkhole::python::bind_registration(m);  // before the control, whose signatures name the registration
    darkhole::python::bind_band(m);  // before the control's signatures name its classes
    darkhole::python::bind_control(m);
    darkhole::python::bind_band_estimation(m);
    darkhole::python::bind_instrument(m);
    darkhole::python::bind_experiment(m);
}
