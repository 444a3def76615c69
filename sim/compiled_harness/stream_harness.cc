// The C++ harness of akcel's compiled engine (sim/compiled.py fills in the @KEYS@).
// Harness version @VERSION@; generated per component, do not edit the copy in build/.
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <vector>
#include "V@TOP@.h"
#include "verilated.h"

static FILE *fin, *fout;
static void rd(void *p, size_t n) {
    if (n && fread(p, 1, n, fin) != n) { fprintf(stderr, "akcel harness: short input\n"); exit(3); }
}
static void wr(const void *p, size_t n) { if (n) fwrite(p, 1, n, fout); }
static uint64_t rd64() { uint64_t v; rd(&v, 8); return v; }
static uint8_t rd8() { uint8_t v; rd(&v, 1); return v; }

struct Feeder {
    int words; uint64_t n = 0, k = 0; uint32_t gap = 0; bool gaps = false, done = false;
    std::vector<uint32_t> data, gap_list; std::vector<uint64_t> cyc;
    void load() {
        n = rd64(); data.resize(n * words); rd(data.data(), data.size() * 4);
        gaps = rd8();
        if (gaps) { gap_list.resize(n); rd(gap_list.data(), n * 4); }
        cyc.reserve(n); k = 0; gap = (n && gaps) ? gap_list[0] : 0; done = (n == 0);
    }
    bool valid() const { return !done && gap == 0; }
    const uint32_t *item() const { return &data[(k < n ? k : 0) * words]; }
};

struct Collector {
    int words; uint64_t expect = 0, got = 0, idle = 0, nbits = 0; bool pattern = false, done = false;
    uint8_t ready = 1; std::vector<uint8_t> bits; std::vector<uint32_t> data; std::vector<uint64_t> cyc;
    void load() {
        expect = rd64(); pattern = rd8();
        if (pattern) { nbits = rd64(); bits.resize((nbits + 7) / 8); rd(bits.data(), bits.size()); }
        data.reserve((expect + 64) * words); cyc.reserve(expect + 64);
    }
    uint8_t ready_at(uint64_t c) const {
        if (!pattern || c >= nbits) return 1;
        return (bits[c >> 3] >> (c & 7)) & 1;
    }
};

int main(int argc, char **argv) {
    if (argc != 3) { fprintf(stderr, "usage: %s IN OUT\n", argv[0]); return 2; }
    fin = fopen(argv[1], "rb"); if (!fin) { perror(argv[1]); return 2; }
    if (rd64() != @MAGIC_IN@ull) { fprintf(stderr, "akcel harness: bad input file\n"); return 2; }
    const uint64_t max_cycles = rd64(), drain = rd64(), hard_stop = rd64();
    VerilatedContext ctx;
    V@TOP@ *top = new V@TOP@(&ctx);
    uint32_t cfg[@CFG_WORDS@ + 1];
    Feeder fe[@N_IN@ + 1]; Collector co[@N_OUT@ + 1];
@LOAD@
    fclose(fin);
@SET_CONFIG@
@CLK_LOW@
    uint64_t cycle = 0;
    bool timed_out = false;
    for (;;) {
        bool all_done = true;
        for (int j = 0; j < @N_IN@; j++) all_done &= fe[j].done;
        for (int j = 0; j < @N_OUT@; j++) all_done &= co[j].done;
        if (all_done) break;
        if (cycle > hard_stop) { timed_out = true; break; }
        // drive the inputs for this cycle, settle, sample (the values a clock edge sees)
        for (int j = 0; j < @N_OUT@; j++) if (!co[j].done) co[j].ready = co[j].ready_at(cycle);
@DRIVE@
        top->eval();
        bool in_fire[@N_IN@ + 1]; bool out_fire[@N_OUT@ + 1];
@SAMPLE@
@EDGE@
        cycle++;
        for (int j = 0; j < @N_IN@; j++) {
            Feeder &f = fe[j];
            if (f.done) continue;
            if (in_fire[j]) {
                f.cyc.push_back(cycle); f.k++;
                if (f.k == f.n) f.done = true; else f.gap = f.gaps ? f.gap_list[f.k] : 0;
            } else if (f.gap) {
                f.gap--;
            }
        }
        for (int j = 0; j < @N_OUT@; j++) {
            Collector &c = co[j];
            if (c.done) continue;
            if (out_fire[j]) c.cyc.push_back(cycle);
            if (c.got >= c.expect && ++c.idle > drain) c.done = true;
            if (cycle > max_cycles) c.done = true;
        }
    }
    fout = fopen(argv[2], "wb"); if (!fout) { perror(argv[2]); return 2; }
    uint64_t hdr[3] = {@MAGIC_OUT@ull, cycle, timed_out ? 1ull : 0ull};
    wr(hdr, sizeof hdr);
    for (int j = 0; j < @N_IN@; j++) { wr(&fe[j].k, 8); wr(fe[j].cyc.data(), fe[j].k * 8); }
    for (int j = 0; j < @N_OUT@; j++) {
        wr(&co[j].got, 8); wr(co[j].data.data(), co[j].got * co[j].words * 4);
        wr(co[j].cyc.data(), co[j].got * 8);
    }
    uint32_t obs[@OBS_WORDS@ + 1];
@OBSERVE@
    fclose(fout);
    top->final();
    delete top;
    return 0;
}
