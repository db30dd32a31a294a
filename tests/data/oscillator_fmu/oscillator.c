/* A damped oscillator with a cubic spring as an FMI 2.0 Model Exchange FMU, written by hand
 * for the tests of optdisc's FMU plants (tests/test_fmu_plant.py builds and zips it).
 *
 *   x' = v
 *   v' = (F - k x - k3 x^3 - c v) / m
 *   y  = x,  a = v'
 *
 * Value references: 0 x, 1 der(x), 2 v, 3 der(v), 4 F, 5 y, 6 a, 7 m, 8 k, 9 c, 10 k3.
 * Compile-time switches make it misbehave for the bad-input tests:
 *   OSC_FAIL_ERROR  reading a derivative (fmi2GetDerivatives, fmi2GetReal) returns fmi2Error
 *   OSC_FAIL_NAN    der(v) and a are NaN
 *   OSC_DD_OFFSET   fmi2GetDirectionalDerivative adds this to every partial derivative (to
 *                   tell which Jacobian the importer uses)
 *   OSC_ROUGH       der(v) and a are rounded to multiples of this (a table's resolution:
 *                   equations too rough for central differences)
 */
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include "fmi2Functions.h"

#define NVR 11

typedef struct {
    fmi2Real r[NVR];
    fmi2Real time;
    const fmi2CallbackFunctions *cb;
    fmi2String name;
} Osc;

static void evaluate(Osc *s) {
    const fmi2Real x = s->r[0], v = s->r[2], F = s->r[4];
    const fmi2Real m = s->r[7], k = s->r[8], c = s->r[9], k3 = s->r[10];
    s->r[1] = v;
    s->r[3] = (F - k * x - k3 * x * x * x - c * v) / m;
    s->r[5] = x;
#if defined(OSC_ROUGH)
    s->r[3] = OSC_ROUGH * nearbyint(s->r[3] / OSC_ROUGH);
#endif
    s->r[6] = s->r[3];
#if defined(OSC_FAIL_NAN)
    s->r[3] = NAN;
    s->r[6] = NAN;
#endif
}

/* d r[unknown] / d r[known] */
static fmi2Real partial(const Osc *s, fmi2ValueReference unknown, fmi2ValueReference known) {
    const fmi2Real x = s->r[0], v = s->r[2], F = s->r[4];
    const fmi2Real m = s->r[7], k = s->r[8], c = s->r[9], k3 = s->r[10];
    const fmi2Real acc = (F - k * x - k3 * x * x * x - c * v) / m;
    switch (unknown) {
    case 1:
        return known == 2 ? 1.0 : 0.0;
    case 5:
        return known == 0 ? 1.0 : 0.0;
    case 3:
    case 6:
        switch (known) {
        case 0: return -(k + 3.0 * k3 * x * x) / m;
        case 2: return -c / m;
        case 4: return 1.0 / m;
        case 7: return -acc / m;
        case 8: return -x / m;
        case 9: return -v / m;
        case 10: return -x * x * x / m;
        default: return 0.0;
        }
    default:
        return 0.0;
    }
}

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cat[]) {
    (void)c; (void)on; (void)n; (void)cat;
    return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid,
                              fmi2String location, const fmi2CallbackFunctions *cb,
                              fmi2Boolean visible, fmi2Boolean logging) {
    (void)location; (void)visible; (void)logging;
    if (type != fmi2ModelExchange || strcmp(guid, "{8c4e810f-3df3-4a00-8276-176fa3c9f000}"))
        return NULL;
    Osc *s = calloc(1, sizeof(Osc));
    if (!s) return NULL;
    s->cb = cb;
    s->name = name;
    s->r[4] = 1.0;   /* F */
    s->r[7] = 2.0;   /* m */
    s->r[8] = 8.0;   /* k */
    s->r[9] = 1.2;   /* c */
    s->r[10] = 0.5;  /* k3 */
    evaluate(s);
    return s;
}

void fmi2FreeInstance(fmi2Component c) { free(c); }

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean tolDefined, fmi2Real tol,
                               fmi2Real start, fmi2Boolean stopDefined, fmi2Real stop) {
    (void)tolDefined; (void)tol; (void)stopDefined; (void)stop;
    ((Osc *)c)->time = start;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) { (void)c; return fmi2OK; }
fmi2Status fmi2ExitInitializationMode(fmi2Component c) { evaluate(c); return fmi2OK; }
fmi2Status fmi2Terminate(fmi2Component c) { (void)c; return fmi2OK; }
fmi2Status fmi2Reset(fmi2Component c) { (void)c; return fmi2OK; }

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real value[]) {
    Osc *s = c;
    evaluate(s);
    for (size_t i = 0; i < n; i++) {
        if (vr[i] >= NVR) return fmi2Error;
#if defined(OSC_FAIL_ERROR)
        if (vr[i] == 1 || vr[i] == 3) return fmi2Error;
#endif
        value[i] = s->r[vr[i]];
    }
    return fmi2OK;
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                       const fmi2Real value[]) {
    Osc *s = c;
    for (size_t i = 0; i < n; i++) {
        if (vr[i] >= NVR) return fmi2Error;
        s->r[vr[i]] = value[i];
    }
    return fmi2OK;
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer v[]) {
    (void)c; (void)vr; (void)v; return n ? fmi2Error : fmi2OK;
}
fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean v[]) {
    (void)c; (void)vr; (void)v; return n ? fmi2Error : fmi2OK;
}
fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[]) {
    (void)c; (void)vr; (void)v; return n ? fmi2Error : fmi2OK;
}
fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                          const fmi2Integer v[]) {
    (void)c; (void)vr; (void)v; return n ? fmi2Error : fmi2OK;
}
fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                          const fmi2Boolean v[]) {
    (void)c; (void)vr; (void)v; return n ? fmi2Error : fmi2OK;
}
fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                         const fmi2String v[]) {
    (void)c; (void)vr; (void)v; return n ? fmi2Error : fmi2OK;
}

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *st) { (void)c; (void)st; return fmi2Error; }
fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate st) { (void)c; (void)st; return fmi2Error; }
fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *st) { (void)c; (void)st; return fmi2Error; }
fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate st, size_t *n) {
    (void)c; (void)st; (void)n; return fmi2Error;
}
fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate st, fmi2Byte b[], size_t n) {
    (void)c; (void)st; (void)b; (void)n; return fmi2Error;
}
fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t n, fmi2FMUstate *st) {
    (void)c; (void)st; (void)b; (void)n; return fmi2Error;
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown[],
                                        size_t nUnknown, const fmi2ValueReference vKnown[],
                                        size_t nKnown, const fmi2Real dvKnown[],
                                        fmi2Real dvUnknown[]) {
    Osc *s = c;
    for (size_t i = 0; i < nUnknown; i++) {
        dvUnknown[i] = 0.0;
        for (size_t j = 0; j < nKnown; j++) {
#if defined(OSC_DD_OFFSET)
            dvUnknown[i] += (partial(s, vUnknown[i], vKnown[j]) + OSC_DD_OFFSET) * dvKnown[j];
#else
            dvUnknown[i] += partial(s, vUnknown[i], vKnown[j]) * dvKnown[j];
#endif
        }
    }
    return fmi2OK;
}

fmi2Status fmi2EnterEventMode(fmi2Component c) { (void)c; return fmi2OK; }

fmi2Status fmi2NewDiscreteStates(fmi2Component c, fmi2EventInfo *info) {
    (void)c;
    info->newDiscreteStatesNeeded = fmi2False;
    info->terminateSimulation = fmi2False;
    info->nominalsOfContinuousStatesChanged = fmi2False;
    info->valuesOfContinuousStatesChanged = fmi2False;
    info->nextEventTimeDefined = fmi2False;
    info->nextEventTime = 0.0;
    return fmi2OK;
}

fmi2Status fmi2EnterContinuousTimeMode(fmi2Component c) { (void)c; return fmi2OK; }

fmi2Status fmi2CompletedIntegratorStep(fmi2Component c, fmi2Boolean noSet, fmi2Boolean *enter,
                                       fmi2Boolean *terminate) {
    (void)c; (void)noSet;
    *enter = fmi2False;
    *terminate = fmi2False;
    return fmi2OK;
}

fmi2Status fmi2SetTime(fmi2Component c, fmi2Real t) { ((Osc *)c)->time = t; return fmi2OK; }

fmi2Status fmi2SetContinuousStates(fmi2Component c, const fmi2Real x[], size_t n) {
    Osc *s = c;
    if (n != 2) return fmi2Error;
    s->r[0] = x[0];
    s->r[2] = x[1];
    return fmi2OK;
}

fmi2Status fmi2GetDerivatives(fmi2Component c, fmi2Real dx[], size_t n) {
    Osc *s = c;
    if (n != 2) return fmi2Error;
    evaluate(s);
#if defined(OSC_FAIL_ERROR)
    return fmi2Error;
#endif
    dx[0] = s->r[1];
    dx[1] = s->r[3];
    return fmi2OK;
}

fmi2Status fmi2GetEventIndicators(fmi2Component c, fmi2Real z[], size_t n) {
    (void)c; (void)z; return n ? fmi2Error : fmi2OK;
}

fmi2Status fmi2GetContinuousStates(fmi2Component c, fmi2Real x[], size_t n) {
    Osc *s = c;
    if (n != 2) return fmi2Error;
    x[0] = s->r[0];
    x[1] = s->r[2];
    return fmi2OK;
}

fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component c, fmi2Real x[], size_t n) {
    (void)c;
    for (size_t i = 0; i < n; i++) x[i] = 1.0;
    return fmi2OK;
}
