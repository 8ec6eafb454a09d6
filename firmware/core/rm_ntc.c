/* rm_ntc.c - see rm_ntc.h. The table is generated from shared/thermistor.json. */
#include "rm_ntc.h"

#include "rm_ntc_table.h"

int16_t rm_ntc_temp_c_q8(uint16_t adc_counts)
{
    const uint32_t step = (uint32_t)1 << RM_NTC_TABLE_SHIFT;
    uint32_t counts = adc_counts;
    if (counts > RM_NTC_ADC_MAX) counts = RM_NTC_ADC_MAX;
    uint32_t i = counts >> RM_NTC_TABLE_SHIFT;
    int32_t frac = (int32_t)(counts & (step - 1u));
    int32_t lo = rm_ntc_table_c_q8[i];
    int32_t hi = rm_ntc_table_c_q8[i + 1u];
    /* |hi - lo| < 2^16 and frac < 32: the product fits int32. Rounds half up; the result
     * lies between lo and hi, so it fits int16. */
    int32_t delta = (hi - lo) * frac + (int32_t)(step >> 1);
    return (int16_t)(lo + (delta >> RM_NTC_TABLE_SHIFT));
}

int32_t rm_ntc_check(uint16_t adc_counts)
{
    if (adc_counts < RM_NTC_ADC_VALID_MIN) return RM_NTC_SHORTED;
    if (adc_counts > RM_NTC_ADC_VALID_MAX) return RM_NTC_OPEN;
    return RM_NTC_OK;
}

uint16_t rm_ntc_adc_valid_min(void)
{
    return RM_NTC_ADC_VALID_MIN;
}

uint16_t rm_ntc_adc_valid_max(void)
{
    return RM_NTC_ADC_VALID_MAX;
}
