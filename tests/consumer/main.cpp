// A program outside the project: builds a small coronagraph model and writes a FITS file.
#include <darkhole/darkhole.hpp>
#include <darkhole/io/io.hpp>

#include <cstdio>

int main(int argc, char** argv) {
    using namespace darkhole;
    const PupilGrid grid(32, 8.0);
    const FocalGrid detector(4.0, 32);
    const Image pupil = circular_aperture(grid);
    NoCoronagraph psf(grid, detector);
    DeformableMirror dm(grid, DmGeometry{.actuators_across = 9, .pitch = 1.0 / 8});
    OpticalModel<NoCoronagraph> model(psf, pupil, dm, 1.6e-6);
    const Image image = model.normalized_intensity(model.flat_command());
    if (argc > 1) write_fits(argv[1], image, {{"WAVELEN", 1.6e-6, "m"}});
    std::printf("peak %.6f\n", image.maxCoeff());
    return image.maxCoeff() > 0.5 && image.maxCoeff() <= 1.0 ? 0 : 1;
}
