"""The block registry: command-line block names -> RTL classes and their default parameters.

``akcel export``, ``akcel synth``, the lint / cross-simulation tests and
``bench/bench_synth.py`` all find blocks here. Imports are lazy: a block whose module
is not written yet (or fails to import) gives a :class:`RegistryError` naming it, and
the other blocks keep working.

``--params key=value,...`` (:func:`parse_params`) is checked against the block
constructor's signature: unknown keys, and values that do not parse as the type of the
parameter's default (``int``, ``bool``, ``float``, ``str``), are errors naming the key,
the value and what is allowed.
"""

from __future__ import annotations

import importlib
import inspect
from dataclasses import dataclass, field

from model.errors import ConfigError


class RegistryError(ConfigError):
    """An unknown block name, a block that cannot be loaded, or a bad ``--params``."""


@dataclass(frozen=True)
class Block:
    """One exportable block."""

    name: str  #: command-line name, also the Verilog module name
    module: str  #: Python module holding the class
    cls: str | tuple[str, ...]  #: class name (or candidates, first found wins)
    summary: str  #: one line for ``--help`` and docs/fpga.md
    params: dict = field(default_factory=dict)  #: defaults that differ from the class's
    #: function of the other keyword arguments giving the ones that cannot come from the
    #: command line (e.g. the sampler's texture contents), or None
    derived: object = None
    #: function of no arguments giving entries to record among the parameters (readable
    #: forms of derived ones, e.g. the top's TopConfig), or None
    shown: object = None

    def load(self) -> type:
        """Import the block's class, or raise :class:`RegistryError` saying why not."""
        try:
            mod = importlib.import_module(self.module)
        except ModuleNotFoundError as exc:
            if exc.name == self.module:
                raise RegistryError(
                    f"block {self.name!r}: its RTL module {self.module} does not exist yet"
                ) from None
            raise RegistryError(
                f"block {self.name!r}: importing {self.module} failed: {exc}"
            ) from exc
        except Exception as exc:  # a block under construction must not break the others
            raise RegistryError(
                f"block {self.name!r}: importing {self.module} failed: {type(exc).__name__}: {exc}"
            ) from exc
        names = (self.cls,) if isinstance(self.cls, str) else self.cls
        for name in names:
            if hasattr(mod, name):
                return getattr(mod, name)
        raise RegistryError(f"block {self.name!r}: {self.module} has no class {' or '.join(names)}")

    def constructor_params(self) -> dict[str, inspect.Parameter]:
        sig = inspect.signature(self.load().__init__)
        return {
            k: p
            for k, p in sig.parameters.items()
            if k != "self" and p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)
        }

    def defaults(self) -> dict:
        """Every constructor parameter with the value this registry builds it with."""
        out = {}
        for k, p in self.constructor_params().items():
            if p.default is not inspect.Parameter.empty:
                out[k] = p.default
        out.update(self.params)
        if self.shown is not None:
            out.update(self.shown())
        return out

    def build(self, params: dict | str | None = None):
        """An instance with the registry defaults, overridden by ``params``."""
        if isinstance(params, str):
            params = parse_params(self, params)
        kwargs = dict(self.params)
        kwargs.update(params or {})
        if self.derived is not None:
            for k, v in self.derived(kwargs).items():
                kwargs.setdefault(k, v)
        missing = [
            k
            for k, p in self.constructor_params().items()
            if p.default is inspect.Parameter.empty and k not in kwargs
        ]
        if missing:
            raise RegistryError(
                f"block {self.name!r}: parameters {missing} have no default; "
                f"give them with --params"
            )
        return self.load()(**kwargs)


def _sampler_texture(kwargs: dict) -> dict:
    """A seeded random DXT1 texture of the requested size (synthesis only needs its shape;
    the contents go into the block RAM's init)."""
    import numpy as np

    w, h = int(kwargs.get("width", 64)), int(kwargs.get("height", 64))
    rng = np.random.default_rng(0)
    blocks = rng.integers(0, 1 << 63, (max(1, h // 4), max(1, w // 4)), dtype=np.uint64)
    return {"blocks": blocks * np.uint64(2) + np.uint64(1)}


def _full_top_config():
    """The TopConfig every full scene renders with: two texture units, two Blinn lights,
    accumulation unit (AA sums up to 16 passes)."""
    from hdl.top import TopConfig

    return TopConfig(tmus=2, lights=2, specular="blinn", accum=True, accum_max_weight=16)


def _gouraud_top_config():
    """The Gouraud-only top: rasterizer -> combine -> pixel engine, no texture units."""
    from hdl.top import TopConfig

    return TopConfig()


def _config(make):
    # ``config`` is a TopConfig (not settable from the command line): derived, and shown
    # in the recorded parameters as its repr
    return lambda kwargs: {"config": make()}, lambda: {"config": repr(make())}


#: every block by command-line name. ``top`` is the whole accelerator (issue 7): the full
#: path (``top_gouraud`` the Gouraud-only one), ``top4`` four pipes of it.
BLOCKS: dict[str, Block] = {
    b.name: b
    for b in (
        Block(
            "dxt1",
            "hdl.dxt1",
            "DXT1Decoder",
            "DXT1 (BC1) texel decoder, one lane, ideal palette",
            {"mode": "ideal", "lanes": 1},
        ),
        Block(
            "gouraud",
            "hdl.raster",
            "Rasterizer",
            "triangle rasterizer: edge walk, Gouraud colour and depth iteration",
        ),
        Block(
            "bump",
            "hdl.lighting",
            "LightingUnit",
            "per-pixel DOT3 bump mapping and Phong lighting (1 light, 28 DSPs + LUT multipliers)",
            {"n_lights": 1, "dsp_budget": 28},
        ),
        Block(
            "accum",
            "hdl.accum",
            "AccumBlender",
            "accumulation-buffer blender for multi-pass AA (320x240 buffer)",
            {"width": 320, "height": 240},
        ),
        Block(
            "accum_unit",
            "hdl.accum_unit",
            "AccumUnit",
            "accumulation unit of the top: AA passes through memory (max_weight 16, 2 words/px)",
        ),
        Block(
            "combine",
            "hdl.combine",
            "ColourCombine",
            "colour combine: texture modulate/decal, lit colour, specular add",
        ),
        Block(
            "pixel",
            "hdl.pixel",
            "PixelEngine",
            "pixel engine: depth test and write, colour write, alpha blend",
        ),
        Block(
            "sampler",
            "hdl.sampler",
            "TextureSampler",
            "texture sampler: 64x64 DXT1 texture in a ROM (LUTs), bilinear, 4 decoder lanes",
            {"width": 64, "height": 64},
            _sampler_texture,
        ),
        Block(
            "tmu",
            "hdl.tmu",
            "TextureUnit",
            "texture unit: memory-port texel fetch, 64-line cache, DXT1, bilinear/trilinear",
        ),
        Block(
            "texcoord",
            "hdl.texcoord",
            "TexCoordUnit",
            "texture-coordinate unit: perspective divide and per-pixel mip LOD (2 TMUs)",
        ),
        Block(
            "top4",
            "hdl.top",
            "MultiPipeTop",
            "four full accelerator pipes, scan-line bands, one memory channel each",
            {"pipes": 4},
            *_config(_full_top_config),
        ),
        Block(
            "top",
            "hdl.top",
            ("AcceleratorTop", "AkcelTop", "Accelerator", "Top"),
            "the whole accelerator, one pipe: texcoord, 2 TMUs, lighting (2 lights), "
            "combine, pixel engine, accumulation unit, memory arbiter",
            {},
            *_config(_full_top_config),
        ),
        Block(
            "top_gouraud",
            "hdl.top",
            "AcceleratorTop",
            "the Gouraud-only accelerator, one pipe: rasterizer, combine, pixel engine, arbiter",
            {},
            *_config(_gouraud_top_config),
        ),
        Block(
            "top4_gouraud",
            "hdl.top",
            "MultiPipeTop",
            "four Gouraud-only accelerator pipes, one memory channel each",
            {"pipes": 4},
            *_config(_gouraud_top_config),
        ),
    )
}


def get_block(name: str) -> Block:
    try:
        return BLOCKS[name]
    except KeyError:
        raise RegistryError(f"unknown block {name!r}; blocks: {', '.join(BLOCKS)}") from None


def available_blocks() -> dict[str, str | None]:
    """name -> None if the block loads, else the reason it does not."""
    out = {}
    for name, block in BLOCKS.items():
        try:
            block.load()
            out[name] = None
        except RegistryError as exc:
            out[name] = str(exc)
    return out


_TRUE = {"1", "true", "yes", "on"}
_FALSE = {"0", "false", "no", "off"}


def _convert(block: Block, key: str, text: str, default):
    want = type(default) if default is not None else None
    try:
        if want is bool:
            low = text.lower()
            if low in _TRUE | _FALSE:
                return low in _TRUE
            raise ValueError
        if want is int:
            return int(text, 0)
        if want is float:
            return float(text)
        if want is str or want is None:
            if want is None:  # no typed default: take a number when it looks like one
                for conv in (lambda t: int(t, 0), float):
                    try:
                        return conv(text)
                    except ValueError:
                        pass
            return text
    except ValueError:
        kind = {int: "an integer", bool: "true or false", float: "a number"}.get(want, "valid")
        raise RegistryError(
            f"block {block.name!r}: --params {key}={text!r} is not {kind} (default {default!r})"
        ) from None
    raise RegistryError(
        f"block {block.name!r}: parameter {key!r} (default {default!r}, a "
        f"{type(default).__name__}) cannot be set from the command line"
    )


def parse_params(block: Block | str, text: str | None) -> dict:
    """``"lanes=2,mode=exact"`` -> ``{"lanes": 2, "mode": "exact"}``, typed and checked."""
    if isinstance(block, str):
        block = get_block(block)
    if not text:
        return {}
    known = block.constructor_params()
    defaults = block.defaults()
    out = {}
    for item in text.split(","):
        item = item.strip()
        if not item:
            continue
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise RegistryError(f"--params: {item!r} is not key=value")
        if key not in known:
            allowed = ", ".join(f"{k}={defaults.get(k, '?')!r}" for k in known) or "none"
            raise RegistryError(
                f"block {block.name!r} has no parameter {key!r}; parameters (defaults): {allowed}"
            )
        if block.shown is not None and key in block.shown():
            raise RegistryError(
                f"block {block.name!r}: parameter {key!r} ({defaults[key]}) cannot be set "
                "from the command line; use the Python API or another block name "
                f"({', '.join(n for n, b in BLOCKS.items() if b.module == block.module)})"
            )
        default = defaults.get(key)
        note = str(known[key].annotation)
        if default is None and not any(t in note for t in ("int", "float", "str", "bool")):
            raise RegistryError(
                f"block {block.name!r}: parameter {key!r} ({note}) cannot be "
                "set from the command line; use the Python API"
            )
        out[key] = _convert(block, key, value.strip(), default)
    return out
