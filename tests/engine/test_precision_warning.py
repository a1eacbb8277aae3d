"""bf16 on a CPU that only emulates it is slower, not faster: the user is told before the run."""

from tram_engine import pipeline
from tram_engine.pipeline import ReconstructOptions, cpu_has_fast_bf16

AVX2_ONLY = "processor\t: 0\nflags\t\t: fpu sse sse2 avx avx2 fma\n"
SAPPHIRE = "processor\t: 0\nflags\t\t: fpu avx2 avx512f avx512_bf16 amx_bf16 amx_tile\n"


def test_native_bf16_is_read_from_the_cpu_flags():
    assert not cpu_has_fast_bf16(AVX2_ONLY)
    assert cpu_has_fast_bf16(SAPPHIRE)
    assert cpu_has_fast_bf16("processor\t: 0\nFeatures\t: fp asimd bf16\n")   # no x86 flags: nothing known


def test_bf16_on_an_emulating_cpu_is_warned(monkeypatch):
    monkeypatch.setattr(pipeline, "cpu_has_fast_bf16", lambda: False)
    warned = pipeline._precision_warnings(ReconstructOptions(backend="paper", precision="bf16", device="cpu"))
    assert len(warned) == 1 and "--precision fp32" in warned[0]
    assert pipeline._precision_warnings(ReconstructOptions(backend="paper", precision="fp32", device="cpu")) == []
    monkeypatch.setattr(pipeline, "cpu_has_fast_bf16", lambda: True)
    assert pipeline._precision_warnings(ReconstructOptions(backend="paper", precision="bf16", device="cpu")) == []
