// A downstream program: renders one galaxy through the installed library and checks that the
// stamp holds unit flux. Exits non-zero on failure.
#include <lensmc/lensmc.hpp>

#include <cmath>
#include <cstdio>
#include <memory>
#include <vector>

int main() {
  const int size = 15;  // odd: centred on its central pixel
  std::vector<double> psf(size * size);
  for (int i = 0; i < size; ++i)
    for (int j = 0; j < size; ++j)
      psf[i * size + j] = std::exp(-0.5 * ((i - 7) * (i - 7) + (j - 7) * (j - 7)) / 4.0);
  lensmc::ConvolverConfig config;
  config.stamp_size = 32;
  auto bank = std::make_shared<const lensmc::TemplateBank>();
  auto convolver = std::make_shared<const lensmc::PSFConvolver>(
      lensmc::PSFImage{psf.data(), size, size}, config);
  lensmc::GalaxyRenderer renderer(bank, convolver, lensmc::Jacobian{});
  lensmc::RenderWorkspace workspace(*convolver);
  std::vector<double> disc(32 * 32);
  renderer.render(lensmc::GalaxyParams{0.2, 0.1, 0.3, 0.0, 0.0}, workspace, disc.data(), nullptr);
  double sum = 0.0;
  for (double v : disc) sum += v;
  std::printf("lensmc %s consumer: disc flux %.12f\n", lensmc::version, sum);
  return std::abs(sum - 1.0) < 1e-10 ? 0 : 1;
}
